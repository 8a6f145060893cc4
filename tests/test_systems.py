"""The MuJoCo systems against independent physics: gym's equations of motion, MuJoCo's own
energy, mass matrix and bias forces, and conservation of energy."""

import os
import subprocess
import sys

import numpy as np
import pytest

from symoden_bench import systems, tasks
from tests.eom import EOM, rk4

NAMES = systems.names()
SAMPLES, SUBSTEPS = 40, 4


def random_states(sys_, rng, n=64):
    q = rng.uniform(-np.pi, np.pi, (n, sys_.nq))
    v = rng.uniform(-3, 3, (n, sys_.nq))
    return q, v


def test_registry_names_and_unknown():
    assert set(NAMES) == {"pendulum", "cartpole", "acrobot", "cartpole-fa", "acrobot-fa"}
    with pytest.raises(KeyError, match="known systems: pendulum, cartpole, acrobot"):
        systems.load("double-pendulum")


def test_parameters_are_the_papers():
    """docs/paper.md: the parameters behind the paper's numbers, read off the compiled MJCF."""
    p = systems.load("pendulum")
    assert (p.m, p.l_c, p.gravity) == (1.0, 0.5, 10.0)
    assert p.mass_matrix(np.zeros((1, 1)))[0, 0, 0] == pytest.approx(1 / 3, abs=1e-15)
    for name in ("cartpole", "cartpole-fa"):
        c = systems.load(name)
        assert (c.m_c, c.m_p, c.l, c.gravity) == (0.5, 0.5, 0.5, 9.8)
        assert c.I_c == pytest.approx(0.5 * 1.0 ** 2 / 12, abs=1e-16)       # rod of length 1
    for name in ("acrobot", "acrobot-fa"):
        a = systems.load(name)
        assert (a.m1, a.m2, a.l1, a.lc1, a.lc2, a.I1, a.I2, a.gravity) == (
            1, 1, 1, 0.5, 0.5, 1, 1, 9.8)


@pytest.mark.parametrize("name", NAMES)
def test_model_rules(name):
    m = systems.load(name).model
    assert m.opt.integrator == 1 and m.ngeom > 0                 # RK4
    assert m.opt.timestep * 4 in (0.05, 0.02)                     # dt / 4 of its tasks
    assert not m.actuator_ctrllimited.any()
    assert (m.dof_damping == 0).all() and (m.dof_armature == 0).all()


@pytest.mark.parametrize("name", NAMES)
def test_coordinate_split(name):
    s = systems.load(name)
    expected = {"pendulum": ((), (0,)), "cartpole": ((0,), (1,)), "acrobot": ((), (0, 1))}
    assert (s.translational, s.angles) == expected[name.removesuffix("-fa")]
    assert s.fully_actuated == (name.endswith("-fa") or name == "pendulum")


@pytest.mark.parametrize("name", NAMES)
def test_mujoco_matches_independent_equations_of_motion(name, rng):
    """MuJoCo's RK4 against classic RK4 of gym's equations, 40 samples of random piecewise
    constant controls, 4 RK4 substeps each: agreement to 1e-9 in float64."""
    s = systems.load(name)
    q0, v0 = random_states(s, rng)
    u = rng.uniform(-3, 3, (len(q0), SAMPLES, s.nu))
    q, v = s.simulate(q0, v0, u, SAMPLES, dt=SUBSTEPS * s.timestep)
    state = np.concatenate([q0, v0], axis=1)
    ref = [state]
    for k in range(SAMPLES):
        state = rk4(EOM[name], state, u[:, k], s.timestep, SUBSTEPS)[:, -1]
        ref.append(state)
    ref = np.stack(ref, axis=1)
    np.testing.assert_allclose(q, ref[..., :s.nq], rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, ref[..., s.nq:], rtol=0, atol=1e-9)
    assert np.abs(q - q0[:, None]).max() > 0.5                    # it really moved


# Constant by which our V (zero at the stable rest) exceeds MuJoCo's (zero at z = 0): m g l_c for
# the pendulum's rod hanging from z = 0, m_p g l for the pole's hinge at z = 0 (ours is zero
# hanging down, MuJoCo's at horizontal), (m1 lc1 + m2 (l1 + lc2)) g for the acrobot.
OFFSET = {"pendulum": 5.0, "cartpole": 2.45, "acrobot": 19.6}


@pytest.mark.parametrize("name", NAMES)
def test_energy_mass_matrix_bias_match_mujoco(name, rng):
    s = systems.load(name)
    q, v = random_states(s, rng)
    np.testing.assert_allclose(s.mass_matrix(q), s.mj_mass_matrix(q), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(s.bias(q, v), s.mj_bias(q, v), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s.input_matrix(q), s.mj_input_matrix(q), rtol=0, atol=0)
    np.testing.assert_allclose(s.energy(q, v) - s.mj_energy(q, v),
                               OFFSET[name.removesuffix("-fa")], rtol=0, atol=1e-12)
    # the Hamiltonian in (q, p) is the same energy
    np.testing.assert_allclose(s.hamiltonian(q, s.momentum(q, v)), s.energy(q, v), rtol=1e-13)
    # M positive definite, symmetric
    M = s.mass_matrix(q)
    assert np.all(np.linalg.eigvalsh(M) > 0) and np.allclose(M, np.swapaxes(M, -1, -2))


@pytest.mark.parametrize("name", NAMES)
def test_acceleration_is_the_equation_of_motion(name, rng):
    s = systems.load(name)
    q, v = random_states(s, rng)
    u = rng.uniform(-3, 3, (len(q), s.nu))
    a = s.acceleration(q, v, u)
    np.testing.assert_allclose(a, EOM[name](np.concatenate([q, v], 1), u)[:, s.nq:], atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_torch_is_numpy_and_differentiable(name, rng):
    torch = pytest.importorskip("torch")
    s = systems.load(name)
    q, v = random_states(s, rng, 8)
    qt = torch.tensor(q, requires_grad=True)
    vt = torch.tensor(v, requires_grad=True)
    E = s.energy(qt, vt)
    np.testing.assert_allclose(E.detach().numpy(), s.energy(q, v), rtol=1e-14)
    for fn in ("mass_matrix", "potential", "input_matrix", "inverse_mass_matrix"):
        np.testing.assert_allclose(getattr(s, fn)(qt).detach().numpy(), getattr(s, fn)(q),
                                   rtol=1e-14, atol=1e-15)
    dE_dq, dE_dv = torch.autograd.grad(E.sum(), (qt, vt))
    # dE/dv = M v = p; Lagrange: dE/dq = dV/dq + d(T)/dq, and dV/dq = bias(q, 0)
    np.testing.assert_allclose(dE_dv.numpy(), s.momentum(q, v), rtol=1e-13, atol=1e-14)
    dV_dq, = torch.autograd.grad(s.potential(qt).sum(), qt)
    np.testing.assert_allclose(dV_dq.numpy(), s.bias(q, 0 * v), rtol=1e-12, atol=1e-13)


# Energy drift of unforced rollouts. Classic RK4 has local error O(h^5), so over the N = 4 x 40
# steps of a prediction trajectory the energy error is O(N h^5) = O(T h^4): it must shrink about
# 16-fold when h is halved. Its size for the tasks' initial ranges (the data the benchmark uses):
# |E(t) - E(0)| <= DRIFT_BOUND (1 + |E(0)|) over 40 samples (measured: at most 5e-7).
DRIFT_BOUND = 2e-6


@pytest.mark.parametrize("task_name", tasks.names())
def test_unforced_energy_drift_is_rk4s(task_name, rng):
    task = tasks.get(task_name)
    s = task.sys
    q0, v0 = task.sample_initial(rng, 256)
    zero = np.zeros((len(q0), s.nu))
    q, v = s.simulate(q0, v0, zero, 40, task.dt)
    E = s.energy(q, v)
    drift = np.abs(E - E[:, :1]).max(axis=1)
    assert np.all(drift <= DRIFT_BOUND * (1 + np.abs(E[:, 0])))
    fine = type(s)(s.xml_path)                      # same model, half the timestep
    fine.model.opt.timestep /= 2
    fine.timestep /= 2
    qf, vf = fine.simulate(q0, v0, zero, 40, task.dt)
    Ef = fine.energy(qf, vf)
    ratio = drift / np.maximum(np.abs(Ef - Ef[:, :1]).max(axis=1), 1e-300)
    assert 12 < np.median(ratio) < 24                  # fourth order: 2^4 = 16
    fine.close()


@pytest.mark.parametrize("name", NAMES)
def test_work_energy_theorem(name, rng):
    """With g and u constant, E(t) - E(0) = u^T g^T (q(t) - q(0)) exactly (the work of u)."""
    s = systems.load(name)
    q0, v0 = random_states(s, rng)
    u = rng.uniform(-2, 2, (len(q0), s.nu))
    q, v = s.simulate(q0, v0, u, 40, 4 * s.timestep)
    work = np.einsum("bj,bij->bi", u @ s._g.T, q - q0[:, None])
    E0 = s.energy(q0, v0)[:, None]
    assert np.all(np.abs(s.energy(q, v) - E0 - work) <= DRIFT_BOUND * (1 + np.abs(E0)))
    assert np.abs(work).max() > 1                          # the controls did real work


def test_simulate_piecewise_controls_equal_chained_rollouts(rng):
    s = systems.load("acrobot-fa")
    q0, v0 = random_states(s, rng, 5)
    u = rng.uniform(-2, 2, (5, 6, 2))
    q, v = s.simulate(q0, v0, u, 6, dt=0.05)
    assert q.shape == v.shape == (5, 7, 2)
    assert np.array_equal(q[:, 0], q0) and np.array_equal(v[:, 0], v0)
    qk, vk = q0, v0
    for k in range(6):
        qs, vs = s.simulate(qk, vk, u[:, k], 1, dt=0.05)
        qk, vk = qs[:, 1], vs[:, 1]
        np.testing.assert_array_equal(qk, q[:, k + 1])
    # a (B, nu) control is the same as that control repeated
    qc, _ = s.simulate(q0, v0, u[:, 0], 6, dt=0.05)
    qr, _ = s.simulate(q0, v0, np.repeat(u[:, :1], 6, axis=1), 6, dt=0.05)
    np.testing.assert_array_equal(qc, qr)


def test_observe_unobserve_round_trip(rng):
    for name in NAMES:
        s = systems.load(name)
        q, v = random_states(s, rng, 16)
        for kind in ("embed", "qp"):
            x = s.observe(q, v, kind)
            assert x.shape == (16, len(s.observation_names(kind)))
            q2, v2 = s.unobserve(x, kind)
            np.testing.assert_allclose(q2, q, atol=1e-12)
            np.testing.assert_allclose(v2, v, atol=1e-12)
    cart = systems.load("cartpole")
    assert cart.observation_names() == ("x", "cos phi", "sin phi", "xdot", "phidot")
    assert systems.load("acrobot").observation_names() == (
        "cos q1", "cos q2", "sin q1", "sin q2", "q1dot", "q2dot")


@pytest.mark.parametrize("bad, match", [
    (dict(q0=np.zeros((3,))), r"q0 must have shape \(B, 2\)"),
    (dict(v0=np.zeros((3, 3))), r"v0 must have shape \(B, 2\)"),
    (dict(v0=np.zeros((4, 2))), "same batch size"),
    (dict(q0=np.array([[0, np.nan]] * 3)), r"q0 has a non-finite entry at index \(0, 1\)"),
    (dict(v0=np.array([[np.inf, 0]] * 3)), "v0 has a non-finite entry"),
    (dict(u=np.zeros((3, 2))), r"u must have shape \(B, nu\) = \(3, 1\)"),
    (dict(u=np.zeros((3, 4, 1))), r"or \(B, steps, nu\) = \(3, 5, 1\)"),
    (dict(dt=0.007), "not a positive multiple of the cartpole model's timestep 0.005"),
    (dict(dt=-0.01), "not a positive multiple"),
    (dict(steps=2.5), "steps must be a non-negative integer"),
])
def test_simulate_bad_input(bad, match):
    s = systems.load("cartpole")
    args = dict(q0=np.zeros((3, 2)), v0=np.zeros((3, 2)), u=np.zeros((3, 1)), steps=5, dt=0.02)
    args.update(bad)
    with pytest.raises(ValueError, match=match):
        s.simulate(**args)


def test_broken_or_missing_mjcf(tmp_path):
    with pytest.raises(systems.ModelFileError, match="not found"):
        systems.Pendulum(tmp_path / "nope.xml")
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(systems.ModelFileError, match="does not compile"):
        systems.Pendulum(broken)
    euler = tmp_path / "euler.xml"
    euler.write_text((systems.mjcf_dir() / "pendulum.xml").read_text()
                     .replace('integrator="RK4"', 'integrator="Euler"')
                     .replace('file="scene.xml"', f'file="{systems.mjcf_dir() / "scene.xml"}"')
                     .replace('<joint name="hinge"', '<joint name="hinge" damping="0.1"'))
    with pytest.raises(systems.ModelFileError, match='integrator must be "RK4".*dof_damping'):
        systems.Pendulum(euler)


def _python(code, env):
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return run.stdout.strip()


def test_import_chooses_offscreen_gl():
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    # the package chooses the backend at import and loads MuJoCo only when a system is first
    # used, so mujoco is imported under the chosen backend
    code = ("import symoden_bench, os, sys; early = 'mujoco' in sys.modules; "
            "from symoden_bench import systems; "
            "print(os.environ['MUJOCO_GL'], early, 'mujoco' in sys.modules)")
    assert _python(code, env) == "egl False True"
    # a value the user chose is kept ("osmesa" would do, but importing mujoco under it fails
    # where libosmesa6 is not installed)
    assert _python(code, {**env, "MUJOCO_GL": "disable"}) == "disable False True"
