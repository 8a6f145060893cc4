"""Physics of the model families: SymODEN with the true M^-1, V, g is the true vector field;
untrained Hamiltonian models conserve their own H; M^-1 is positive definite; the geometric model
stays on the torus; gradients reach every parameter; the paper's parameter counts."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from symoden_bench import models, tasks
from symoden_bench.models.layers import MLP, PositiveDefinite, set_compute_dtype
from symoden_bench.solvers import odeint
from tests.truth import Fn, true_symoden

# The paper's appendix A: parameters in millions, by paper task and family
PAPER_PARAMS = {
    1: {"naive": 0.36, "unstructured": 0.20, "symoden": 0.13},
    2: {"naive": 0.65, "geometric": 0.46, "unstructured": 0.39, "symoden": 0.14},
    3: {"naive": 1.01, "geometric": 0.82, "unstructured": 0.67, "symoden": 0.51},
    4: {"naive": 1.46, "geometric": 0.97, "unstructured": 0.78, "symoden": 0.51},
}


@pytest.mark.parametrize("name", ["pendulum-qp", "pendulum-embed", "cartpole", "acrobot"])
def test_parameter_counts_are_the_papers(name):
    task = tasks.get(name)
    for family, millions in PAPER_PARAMS[task.paper_task].items():
        n = models.build(family, task).n_params
        # the paper rounds to 0.01M: within 2%, or within its rounding for the small models
        assert abs(n / 1e6 - millions) <= max(0.02 * millions, 0.005), (family, n)


def true_rate(task, q, v, u):
    """dx/dt of the observation from the analytic mechanics (q, v, u as float64 tensors)."""
    s = task.sys
    a = s.acceleration(q, v, u)
    if task.observation == "qp":     # p = M(q) v, dp/dt = d/dt (M v) (M is constant for task 1)
        return torch.cat([v, (s.mass_matrix(q) @ a.unsqueeze(-1)).squeeze(-1)], -1)
    r = [i for i in s.translational]
    phi = list(s.angles)
    return torch.cat([v[:, r], -torch.sin(q[:, phi]) * v[:, phi],
                      torch.cos(q[:, phi]) * v[:, phi], a], -1)


@pytest.mark.parametrize("name", tasks.names())
def test_symoden_with_true_functions_is_the_true_vector_field(name, rng):
    task = tasks.get(name)
    q0, v0 = task.sample_initial(rng, 64)
    q, v = torch.tensor(q0), torch.tensor(v0)
    u = torch.tensor(rng.uniform(-3, 3, (64, task.nu)))
    x = task.observe(q, v)
    f = true_symoden(task)(x, u)
    np.testing.assert_allclose(f.detach().numpy(), true_rate(task, q, v, u).numpy(),
                               rtol=0, atol=1e-6)
    assert torch.linalg.norm(f).item() > 1                   # not trivially zero


def _scramble(model, gain=1.0):
    """Random weights of a larger scale than the initialiser's, so that an untrained model has
    fast, curved dynamics (with the tiny rates of a fresh init RK4 is exact to round-off)."""
    with torch.no_grad():
        for p in model.parameters():
            fan_in = p.shape[-1] if p.ndim > 1 else 1
            p.normal_(0.0, gain / fan_in ** 0.5 if p.ndim > 1 else 0.1)
    return model


def _rollout_H(model, x0, h, T=2.0):
    t = torch.linspace(0, T, 11, dtype=torch.float64)
    u = torch.zeros(len(x0), model.geometry.nu, dtype=torch.float64)
    with torch.no_grad():
        xs = odeint(lambda t, x: model(x, u), x0, t, options={"step_size": h})
    return torch.stack([model.hamiltonian(x) for x in xs]).detach()


@pytest.mark.parametrize("family, name", [("symoden", "pendulum-qp"), ("symoden", "pendulum-embed"),
                                          ("symoden", "cartpole"), ("symoden", "acrobot-fa"),
                                          ("unstructured", "cartpole"), ("hnn", "pendulum-qp"),
                                          ("delan", "cartpole"), ("lnn", "acrobot"),
                                          ("lnn", "pendulum-embed")])
def test_untrained_hamiltonian_models_conserve_their_H(family, name, rng):
    """Unforced, an untrained model's own H (the Lagrangian families: their energy) is conserved
    up to RK4's error: O(h^4)."""
    torch.manual_seed(0)
    task = tasks.get(name)
    model = _scramble(models.build(family, task).double())
    q0, v0 = task.sample_initial(rng, 16)
    x0 = task.observe(torch.tensor(q0), torch.tensor(v0))
    drifts = []
    # a scrambled DeLaN's M = L L^T + 0.01 I can be small, its motion fast: finer steps
    for h in (0.005, 0.0025) if family == "delan" else (0.02, 0.01):
        H = _rollout_H(model, x0, h)
        drifts.append((H - H[0]).abs().max().item())
    scale = H.abs().max().item() + 1
    assert drifts[1] < 1e-5 * scale
    assert 10 < drifts[0] / drifts[1] < 24                      # 2^4 = 16


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 3), st.integers(1, 4), st.integers(0, 2 ** 31 - 1),
       st.floats(0.01, 100.0))
def test_inverse_mass_is_positive_definite(dof, dy, seed, scale):
    torch.manual_seed(seed)
    net = PositiveDefinite(dy, (16, 16), dof, eps=0.1).double()
    y = scale * torch.randn(32, dy, dtype=torch.float64)
    A = net(y)
    assert torch.allclose(A, A.transpose(-1, -2))
    assert torch.linalg.eigvalsh(A).min().item() >= 0.1 - 1e-9


@pytest.mark.parametrize("name", ["pendulum-embed", "cartpole", "acrobot"])
def test_geometric_stays_on_the_torus(name, rng):
    torch.manual_seed(1)
    task = tasks.get(name)
    model = models.build("geometric", task).double()
    G = model.geometry
    q0, v0 = task.sample_initial(rng, 16)
    x0 = task.observe(torch.tensor(q0), torch.tensor(v0))
    u = torch.ones(16, task.nu, dtype=torch.float64)
    t = torch.linspace(0, 1, 6, dtype=torch.float64)
    off = []
    for h in (0.02, 0.01):
        with torch.no_grad():
            xs = odeint(lambda t, x: model(x, u), x0, t, options={"step_size": h})
        c, s = xs[..., G.n:G.n + G.m], xs[..., G.n + G.m:G.dy]
        off.append((c ** 2 + s ** 2 - 1).abs().max().item())
    assert max(off) < 1e-6                                      # integration error only
    naive = models.build("naive", task).double()                 # which the naive model lacks
    with torch.no_grad():
        xs = odeint(lambda t, x: naive(x, u), x0, t, options={"step_size": 0.01})
    c, s = xs[..., G.n:G.n + G.m], xs[..., G.n + G.m:G.dy]
    assert (c ** 2 + s ** 2 - 1).abs().max().item() > 1e-3


@pytest.mark.parametrize("family", models.names())
def test_gradients_reach_every_parameter(family, rng):
    task = tasks.get("pendulum-qp" if family == "hnn" else "cartpole-fa")
    torch.manual_seed(2)
    model = models.build(family, task)
    q0, v0 = task.sample_initial(rng, 32)
    x = task.observe(torch.tensor(q0), torch.tensor(v0)).float()
    u = torch.tensor(rng.uniform(-2, 2, (32, task.nu))).float()
    model(x, u).pow(2).sum().backward()
    # on this task, the networks with one output are the energies (H, V or L): an energy's output
    # bias is its constant, unobservable, so it cannot learn
    constants = {f"{name}.layers.{len(mlp.layers) - 1}.bias" for name, mlp in model.named_modules()
                 if isinstance(mlp, MLP) and mlp.layers[-1].out_features == 1}
    assert constants or family in ("naive", "geometric")
    for pname, p in model.named_parameters():
        if pname in constants:
            assert p.grad is None or p.grad.abs().sum() == 0
            continue
        assert p.grad is not None and p.grad.abs().sum() > 0, pname


def _hide_closed_forms(model):
    """Each network seen only through its forward pass (no `linearize`): the vector field then
    falls back to autograd (create_graph) for the input derivatives."""
    for name, child in list(model.named_children()):
        if hasattr(child, "linearize"):
            setattr(model, name, Fn(child))
    return model


CLOSED_FORM_CASES = [(f, t) for t in ("pendulum-qp", "pendulum-embed", "cartpole", "acrobot-fa")
                     for f in models.names() if models.supports(f, tasks.get(t))]


@pytest.mark.parametrize("family, name", CLOSED_FORM_CASES)
def test_closed_form_derivatives_are_autograds(family, name, rng):
    """The fast path (tanh-MLP input derivatives in closed form) computes the same vector field
    and the same parameter gradient of a loss as autograd with create_graph, float64, to 1e-10."""
    import copy

    task = tasks.get(name)
    torch.manual_seed(1)
    fast = _scramble(models.build(family, task).double())
    slow = _hide_closed_forms(copy.deepcopy(fast))
    q0, v0 = task.sample_initial(rng, 16)
    x = task.observe(torch.tensor(q0), torch.tensor(v0))
    u = torch.tensor(rng.uniform(-2, 2, (16, task.nu)))
    outs = []
    for m in (fast, slow):
        m.zero_grad()
        f = m(x, u)
        f.pow(2).sum().backward()
        grads = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).flatten()
                           for p in m.parameters()])
        outs.append((f.detach(), grads))
    (f1, g1), (f2, g2) = outs
    assert torch.allclose(f1, f2, rtol=1e-10, atol=1e-12)
    assert (g1 - g2).norm() <= 1e-10 * g2.norm()
    assert g2.norm() > 0


@pytest.mark.parametrize("hidden", [(5,), (5, 4, 6)])
def test_mlp_linearization_and_its_backward_are_autograds(hidden):
    """`MLP.linearize`'s value, tangent (jvp), cotangent (vjp) and all-ones cotangent (grad),
    each a node with a hand-written backward, against torch.func's derivatives of the plain
    forward (float64, 1e-12), and their own derivatives in every input and parameter against
    finite differences (torch.autograd.gradcheck)."""
    torch.manual_seed(0)
    net = MLP(3, hidden, 2).double()
    for p in net.parameters():                  # biases and weights away from their init
        p.data.normal_(0, 0.7)
    names = [n for n, _ in net.named_parameters()]
    x, xdot, cot = (torch.randn(7, n, dtype=torch.float64) for n in (3, 3, 2))

    def closed(x, xdot, cot, *params):
        with _params(net, names, params):
            lin = net.linearize(x)
            return lin.out, lin.jvp(xdot), lin.vjp(cot), lin.grad()

    params = [p.detach().clone().requires_grad_(True) for p in net.parameters()]
    out, jvp, vjp, grad = closed(x, xdot, cot, *params)
    f = net.forward
    ref_out, ref_jvp = torch.func.jvp(f, (x,), (xdot,))
    _, pull = torch.func.vjp(f, x)
    assert torch.allclose(out, ref_out, rtol=1e-12, atol=1e-12)
    assert torch.allclose(jvp, ref_jvp, rtol=1e-12, atol=1e-12)
    assert torch.allclose(vjp, pull(cot)[0], rtol=1e-12, atol=1e-12)
    assert torch.allclose(grad, pull(torch.ones_like(cot))[0], rtol=1e-12, atol=1e-12)
    inputs = (x.requires_grad_(True), xdot.requires_grad_(True), cot.requires_grad_(True),
              *params)
    assert torch.autograd.gradcheck(closed, inputs)


class _params:
    """Within the block, a module's parameters are the given tensors (for gradcheck)."""

    def __init__(self, module, names, tensors):
        self.module, self.names, self.tensors = module, names, tensors

    def __enter__(self):
        self.saved = {}
        for name, t in zip(self.names, self.tensors):
            mod_name, _, attr = name.rpartition(".")
            mod = self.module.get_submodule(mod_name)
            self.saved[name] = mod._parameters[attr]
            mod._parameters[attr] = t

    def __exit__(self, *exc):
        for name, p in self.saved.items():
            mod_name, _, attr = name.rpartition(".")
            self.module.get_submodule(mod_name)._parameters[attr] = p


# measured (relative norms, field / gradient): symoden 0.009 / 0.012, geometric 0.010 / 0.010,
# naive 0.003 / 0.003, unstructured 0.008 / 0.080 (its loss gradient passes through dH/dz, the
# 500-wide H network's backward in bfloat16, twice)
GRAD_BF16 = {"unstructured": 0.12}


@pytest.mark.parametrize("family", [f for f in models.names()
                                    if models.supports(f, tasks.get("cartpole"))])
def test_mixed_precision_is_float32_to_bfloat16_precision(family, rng):
    """With the hidden layers' products in bfloat16 (`set_compute_dtype`), the vector field and
    the parameter gradient of a loss stay within a few bfloat16 roundings (2^-8 = 0.4% each) of
    float32's, and are not float32's (the low precision is really used); None restores float32
    to the bit."""
    task = tasks.get("cartpole")
    torch.manual_seed(1)
    model = _scramble(models.build(family, task))
    q0, v0 = task.sample_initial(rng, 64)
    x = task.observe(torch.tensor(q0), torch.tensor(v0)).float()
    u = torch.tensor(rng.uniform(-2, 2, (64, task.nu))).float()

    def field_and_grad():
        model.zero_grad()
        f = model(x, u)
        f.pow(2).sum().backward()
        return f.detach(), torch.cat([p.grad.flatten() for p in model.parameters()
                                      if p.grad is not None])
    f32, g32 = field_and_grad()
    set_compute_dtype(model, torch.bfloat16)
    f16, g16 = field_and_grad()
    set_compute_dtype(model, None)
    f32_again, g32_again = field_and_grad()
    assert not torch.equal(f16, f32)
    assert (f16 - f32).norm() <= 2e-2 * f32.norm()
    assert (g16 - g32).norm() <= GRAD_BF16.get(family, 3e-2) * g32.norm()
    assert torch.equal(f32_again, f32) and torch.equal(g32_again, g32)
