"""Classic RK4 in torch: MuJoCo's integrator, order of accuracy, gradients, delegation."""

import numpy as np
import pytest
import torch
import torchdiffeq

from symoden_bench import systems
from symoden_bench.solvers import FIXED_STEP, odeint


def _vector_field(s, u):
    """ds/dt of s = (q, v) with u held, from the system's analytic mechanics (torch)."""
    def f(t, state):
        q, v = state[..., :s.nq], state[..., s.nq:]
        return torch.cat([v, s.acceleration(q, v, u)], dim=-1)
    return f


@pytest.mark.parametrize("name", systems.names())
def test_classic_rk4_matches_mujoco(name, rng):
    """40 samples, 4 substeps each, random states and controls: to 1e-10 in float64."""
    s = systems.load(name)
    B, dt = 32, 4 * s.timestep
    q0 = rng.uniform(-np.pi, np.pi, (B, s.nq))
    v0 = rng.uniform(-3, 3, (B, s.nq))
    u = rng.uniform(-3, 3, (B, s.nu))
    q, v = s.simulate(q0, v0, u, 40, dt)
    t = torch.arange(41, dtype=torch.float64) * dt
    y0 = torch.tensor(np.concatenate([q0, v0], 1))
    y = odeint(_vector_field(s, torch.tensor(u)), y0, t, options={"substeps": 4})
    y = y.transpose(0, 1).numpy()
    np.testing.assert_allclose(y[..., :s.nq], q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(y[..., s.nq:], v, rtol=0, atol=1e-10)
    # torchdiffeq's own "rk4" is the 3/8 rule: visibly off MuJoCo's classic RK4
    y38 = torchdiffeq.odeint(_vector_field(s, torch.tensor(u)), y0, t, method="rk4",
                             options={"step_size": s.timestep}).transpose(0, 1).numpy()
    assert np.abs(y38[..., :s.nq] - q).max() > 1e-9


def test_rk38_is_torchdiffeqs_rk4():
    f = lambda t, y: torch.stack([y[1], -torch.sin(y[0]) + 0.3 * torch.cos(t)])  # noqa: E731
    y0 = torch.tensor([1.0, 0.5], dtype=torch.float64)
    t = torch.linspace(0, 2, 21, dtype=torch.float64)
    ours = odeint(f, y0, t, method="rk38")
    theirs = torchdiffeq.odeint(f, y0, t, method="rk4")
    np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=0, atol=1e-14)


@pytest.mark.parametrize("method, order", [("rk4", 4), ("rk38", 4), ("midpoint", 2),
                                           ("euler", 1)])
def test_order_of_accuracy(method, order):
    """Harmonic oscillator y'' = -y to t = 1: halving h divides the error by 2^order."""
    y0 = torch.tensor([1.0, 0.0], dtype=torch.float64)
    t = torch.tensor([0.0, 1.0], dtype=torch.float64)
    exact = torch.tensor([np.cos(1.0), -np.sin(1.0)], dtype=torch.float64)
    f = lambda t, y: torch.stack([y[1], -y[0]])  # noqa: E731
    errs = [(odeint(f, y0, t, method=method, options={"step_size": h})[-1] - exact).norm().item()
            for h in (0.05, 0.025)]
    assert np.log2(errs[0] / errs[1]) == pytest.approx(order, abs=0.15)


def test_gradients_flow_through_the_steps():
    a = torch.tensor(-0.7, dtype=torch.float64, requires_grad=True)
    y0 = torch.tensor([1.3], dtype=torch.float64, requires_grad=True)
    t = torch.linspace(0, 1, 5, dtype=torch.float64)
    assert torch.autograd.gradcheck(
        lambda a, y0: odeint(lambda t, y: a * y, y0, t, options={"step_size": 0.05}), (a, y0))
    # d y(1) / d a for y' = a y is y0 exp(a) (exact solution); RK4 with h = 0.05 to ~1e-7
    y1 = odeint(lambda t, y: a * y, y0, t, options={"step_size": 0.05})[-1, 0]
    da, = torch.autograd.grad(y1, a)
    assert da.item() == pytest.approx(1.3 * np.exp(-0.7), rel=1e-6)


def test_delegates_adaptive_methods_and_rejects_unknown():
    f = lambda t, y: -y  # noqa: E731
    y0 = torch.ones(3, dtype=torch.float64)
    t = torch.tensor([0.0, 1.0], dtype=torch.float64)
    y = odeint(f, y0, t, method="dopri5", rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(y[-1].numpy(), np.exp(-1.0), rtol=1e-8)
    with pytest.raises(ValueError, match="unknown ODE method 'rk5'; known methods: .*dopri5.*rk4"):
        odeint(f, y0, t, method="rk5")
    with pytest.raises(TypeError, match="unknown options"):
        odeint(f, y0, t, options={"step": 0.1})
    assert set(FIXED_STEP) == {"rk4", "rk38", "midpoint", "euler"}
