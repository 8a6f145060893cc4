"""Physics of the field's families (LNN, DeLaN, dissipative SymODEN): each with the system's true
functions plugged in is the true vector field; the dissipative family with D = 0 is SymODEN and
otherwise loses energy at exactly dq/dt^T D dq/dt; their parameter counts sit within 20% of
SymODEN's."""

import numpy as np
import pytest
import torch

from symoden_bench import models, tasks
from symoden_bench.models.base import Geometry, UnsupportedTask
from tests.test_models import _scramble, true_rate
from tests.truth import Fn

EMBEDDED = [t for t in tasks.names() if tasks.get(t).observation != "qp"]


def _states(task, rng, n=64):
    q0, v0 = task.sample_initial(rng, n)
    q, v = torch.tensor(q0), torch.tensor(v0)
    u = torch.tensor(rng.uniform(-3, 3, (n, task.nu)))
    return q, v, u, task.observe(q, v)


def _true_g(task, G):
    return Fn(lambda y: task.sys.input_matrix(G.q_of(y)).reshape(len(y), -1))


def true_lnn(task):
    """LNN whose L is the true L = v^T M(q) v / 2 - V(q) and whose B is the true g."""
    s, G = task.sys, Geometry.of(task)

    def L(x):
        y, v = G.split(x)
        q = G.q_of(y)
        return 0.5 * (v * (s.mass_matrix(q) @ v.unsqueeze(-1)).squeeze(-1)).sum(-1) - s.potential(q)
    return models.get("lnn")(G, L_fn=Fn(L), g_fn=_true_g(task, G)).double()


def true_delan(task):
    s, G = task.sys, Geometry.of(task)
    return models.get("delan")(G, M_fn=Fn(lambda y: s.mass_matrix(G.q_of(y))),
                               V_fn=Fn(lambda y: s.potential(G.q_of(y))),
                               g_fn=_true_g(task, G)).double()


@pytest.mark.parametrize("build", [true_lnn, true_delan], ids=["lnn", "delan"])
@pytest.mark.parametrize("name", EMBEDDED)
def test_lagrangian_families_with_the_true_functions_are_the_true_vector_field(build, name, rng):
    task = tasks.get(name)
    q, v, u, x = _states(task, rng)
    f = build(task)(x, u)
    truth = true_rate(task, q, v, u)
    np.testing.assert_allclose(f.detach().numpy(), truth.numpy(), rtol=0, atol=1e-10)
    assert torch.linalg.norm(truth).item() > 1


@pytest.mark.parametrize("build", [true_lnn, true_delan], ids=["lnn", "delan"])
def test_lagrangian_families_energy_is_the_true_energy(build, rng):
    task = tasks.get("acrobot")
    q, v, _, x = _states(task, rng)
    E = build(task).hamiltonian(x)
    np.testing.assert_allclose(E.detach().numpy(), task.sys.energy(q, v).numpy(), atol=1e-10)


@pytest.mark.parametrize("family", ["lnn", "delan"])
def test_lagrangian_families_refuse_momentum_data_with_the_reason(family):
    assert not models.supports(family, tasks.get("pendulum-qp"))
    with pytest.raises(UnsupportedTask, match="learns from velocities dq/dt.*pendulum-qp"):
        models.build(family, tasks.get("pendulum-qp"))


@pytest.mark.parametrize("name", ["pendulum-qp", "pendulum-embed", "cartpole", "acrobot-fa"])
def test_dissipative_with_zero_damping_is_symoden(name, rng):
    task = tasks.get(name)
    torch.manual_seed(3)
    sym = _scramble(models.build("symoden", task).double())
    G = sym.geometry
    dis = models.get("dissipative")(G, **{**models.get("dissipative").preset(task),
                                          "D_fn": Fn(lambda y: y.new_zeros(len(y), G.dof, G.dof))})
    missing, unexpected = dis.double().load_state_dict(sym.state_dict(), strict=False)
    assert not missing and not unexpected
    q, v, u, x = _states(task, rng)
    torch.testing.assert_close(dis(x, u), sym(x, u), rtol=0, atol=1e-12)
    # and a learned D does change it
    trained = _scramble(models.build("dissipative", task).double())
    trained.load_state_dict({**trained.state_dict(), **sym.state_dict()})
    assert (trained(x, u) - sym(x, u)).abs().max() > 1e-3


@pytest.mark.parametrize("name", ["pendulum-qp", "cartpole", "acrobot-fa"])
def test_dissipative_loses_energy_at_the_damping_power(name, rng):
    """Along the field, dH/dt = -qdot^T D qdot + qdot^T g u (qdot = dH/dp), to round-off: the
    damping only removes energy, and the input adds its power."""
    task = tasks.get(name)
    torch.manual_seed(4)
    model = _scramble(models.build("dissipative", task).double())
    G = model.geometry
    q, v, u, x = _states(task, rng, 32)
    x = x.requires_grad_(True)
    H = model.hamiltonian(x)
    dH_dx, = torch.autograd.grad(H.sum(), x)
    f = model(x, u).detach()
    y = x[:, :G.dy].detach()
    qdot = f[:, :G.dof] if G.kind == "qp" else _qdot(G, y, f)
    D, g = model.damping(y), model.input_matrix(y)
    damping = (qdot * (D @ qdot.unsqueeze(-1)).squeeze(-1)).sum(-1)
    power = (qdot * (g @ u.unsqueeze(-1)).squeeze(-1)).sum(-1)
    dH_dt = (dH_dx * f).sum(-1)
    np.testing.assert_allclose(dH_dt.detach().numpy(), (power - damping).detach().numpy(),
                               rtol=1e-9, atol=1e-9)
    assert damping.min().item() >= -1e-12 and damping.abs().max().item() > 1e-2


def _qdot(G, y, xdot):
    """dq/dt from an embedded state's rate: (rdot, phidot) = (rdot, cos phi d sin - sin phi d cos)."""
    n, m = G.n, G.m
    cos, sin = y[:, n:n + m], y[:, n + m:G.dy]
    dcos, dsin = xdot[:, n:n + m], xdot[:, n + m:G.dy]
    return torch.cat([xdot[:, :n], cos * dsin - sin * dcos], dim=-1)


@pytest.mark.parametrize("name", tasks.names())
def test_new_families_have_symodens_parameter_count_within_20_percent(name):
    task = tasks.get(name)
    base = models.build("symoden", task).n_params
    for family in ("dissipative", "lnn", "delan"):
        if models.supports(family, task):
            assert abs(models.build(family, task).n_params / base - 1) <= 0.2, family
