"""Swing-up controllers (symoden_bench.closedloop) on the true model in symoden_bench.envs: the
LQR from autograd Jacobians against a hand-derived linearization, the energy swing-up with its
LQR catch, MPPI, refusals, and the episode runner's failures."""

from __future__ import annotations

import json
from pathlib import Path

import control as ct
import numpy as np
import pytest
import torch

from symoden_bench import models, tasks
from symoden_bench.closedloop import (LQR, MPPI, ControlModel, ModelLacks, MPPICatch, SwingUpLQR,
                                      TaskMismatch, run_episodes)
from symoden_bench.closedloop.swingup import LQR_WEIGHTS
from symoden_bench.envs.success import HOLD_S, TILT_TOL
from tests.truth import true_symoden

SEEDS = range(5)
RUNS = Path(__file__).parents[1] / "docs" / "results" / "paper" / "runs"


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _hand_linearization(domain):
    """A, B about upright, derived by hand from the systems' docstrings' equations."""
    s = tasks.get({"pendulum": "pendulum-embed", "cartpole": "cartpole"}[domain]).sys
    if domain == "pendulum":
        # J q'' = -m g l_c sin q + u, sin(pi + d) = -d: q'' = (m g l_c / J) d + u / J
        J = s.I_c + s.m * s.l_c ** 2
        return np.array([[0, 1], [s.m * s.gravity * s.l_c / J, 0]]), np.array([[0], [1 / J]])
    # M0 (x'', phi'') = (u, m_p g l phi) about phi = 0, M0 = [[m_c + m_p, m_p l], [m_p l, J]]
    J = s.I_c + s.m_p * s.l ** 2
    M0 = np.array([[s.m_c + s.m_p, s.m_p * s.l], [s.m_p * s.l, J]])
    Minv = np.linalg.inv(M0)
    A = np.zeros((4, 4))
    A[:2, 2:] = np.eye(2)
    A[2:, :2] = Minv @ np.array([[0, 0], [0, s.m_p * s.gravity * s.l]])
    B = np.zeros((4, 1))
    B[2:, 0] = Minv[:, 0]
    return A, B


@pytest.mark.parametrize("domain", ["pendulum", "cartpole"])
@pytest.mark.parametrize("source", ["truth", "symoden-with-true-functions"])
def test_lqr_from_autograd_jacobians_is_the_analytic_lqr(domain, source):
    cm = (ControlModel.truth(domain) if source == "truth" else
          ControlModel.learned(true_symoden(tasks.get(ControlModel.truth(domain).task.name)),
                               domain))
    lqr = LQR(cm, u_max=10.0)
    A, B = _hand_linearization(domain)
    np.testing.assert_allclose(lqr.lin.A, A, atol=1e-8)
    np.testing.assert_allclose(lqr.lin.B, B, atol=1e-8)
    assert np.abs(lqr.lin.u_eq).max() < 1e-8 and lqr.lin.residual < 1e-8
    Q, R = (np.diag(w) for w in LQR_WEIGHTS[domain])
    K, _, _ = ct.lqr(A, B, Q, R)
    np.testing.assert_allclose(lqr.K, K, atol=1e-8, rtol=1e-8)
    # the closed loop of the linearization is stable, and upright itself is not
    assert np.linalg.eigvals(A - B @ K).real.max() < 0
    assert np.linalg.eigvals(A).real.max() > 0


def _uncontrollable_unstable_modes(A, B):
    """Eigenvalues lam of A with Re lam >= -1e-9 where rank [A - lam I, B] < n (PBH): what no
    gain can stabilize."""
    n = len(A)
    return [lam for lam in np.linalg.eigvals(A) if lam.real >= -1e-9 and
            np.linalg.matrix_rank(np.hstack([A - lam * np.eye(n), B]), tol=1e-9) < n]


def test_linearization_in_cos_sin_is_not_stabilizable_and_in_q_v_is():
    cm = ControlModel.truth("pendulum")
    q = torch.tensor([[np.pi]], dtype=torch.float64)
    x0 = cm.observe(q, torch.zeros_like(q))[0]
    A_x, B_x = (J.numpy() for J in torch.func.jacrev(
        lambda x, u: cm.field_x(x[None], u[None])[0], argnums=(0, 1))(
        x0, torch.zeros(1, dtype=torch.float64)))
    # the circle's normal direction (d cos at sin = 0) has eigenvalue 0 and no input reaches it
    assert len(_uncontrollable_unstable_modes(A_x, B_x)) == 1
    with pytest.raises(Exception):
        ct.lqr(A_x, B_x, np.eye(3), np.eye(1))
    lin = cm.linearize()
    assert _uncontrollable_unstable_modes(lin.A, lin.B) == []


def _assert_swung_up(res, u_max):
    assert res.reached.all(), res.failure
    assert np.all(res.peak_abs_u <= u_max + 1e-12)
    assert np.all(res.time_to_target_s + HOLD_S <= (res.x.shape[1] - 1) * res.dt)
    # and still there over the episode's last HOLD_S (the catch does not let go)
    assert res.held.all()


def test_pendulum_swingup_lqr_pumps_at_u2():
    cm = ControlModel.truth("pendulum")
    res = run_episodes(SwingUpLQR(cm, u_max=2.0), "pendulum", seeds=SEEDS, u_max=2.0)
    _assert_swung_up(res, 2.0)
    # |u| <= 2 is below the largest gravity torque (5 N m): it must pump, saturated, for seconds
    assert np.all(res.peak_abs_u > 2.0 - 1e-9) and np.all(res.time_to_target_s > 2.0)
    cos_q = res.x[:, -1, 0]
    assert np.all(cos_q < np.cos(np.pi - TILT_TOL))
    # the LQR alone, from hanging at the same limit, cannot
    alone = run_episodes(LQR(cm, u_max=2.0), "pendulum", seeds=SEEDS[:2], u_max=2.0)
    assert not alone.reached.any()


def test_cartpole_swingup_lqr_within_the_rail():
    cm = ControlModel.truth("cartpole")
    res = run_episodes(SwingUpLQR(cm, u_max=10.0), "cartpole", seeds=SEEDS, u_max=10.0)
    _assert_swung_up(res, 10.0)
    assert np.abs(res.x[:, :, 0]).max() <= 2.4                  # the rail's range, all the way
    assert np.abs(res.x[:, -1, 0]).max() < 0.05                 # and back to the centre


def test_acrobot_swingup_lqr():
    cm = ControlModel.truth("acrobot")
    res = run_episodes(SwingUpLQR(cm, u_max=10.0), "acrobot", seeds=SEEDS[:3], u_max=10.0)
    _assert_swung_up(res, 10.0)


def test_swingup_through_a_learned_models_interface_with_the_true_functions():
    # the learned path (H from the model, the field's control gain, Jacobians through the
    # observation) with a perfect model does what the truth does
    cm = ControlModel.learned(true_symoden(tasks.get("pendulum-embed")), "pendulum")
    assert cm.capabilities == {"field", "energy", "shaping"}
    res = run_episodes(SwingUpLQR(cm, u_max=2.0), "pendulum", seeds=SEEDS[:2], u_max=2.0)
    _assert_swung_up(res, 2.0)
    truth = run_episodes(SwingUpLQR(ControlModel.truth("pendulum"), u_max=2.0), "pendulum",
                         seeds=SEEDS[:2], u_max=2.0)
    np.testing.assert_allclose(res.u, truth.u, atol=1e-6)


def test_a_trained_symoden_swings_the_true_pendulum_up_at_u2():
    # tests/data's SymODEN of pendulum-embed (its README: M^-1, V, g within 0.1% after beta)
    model = models.load(Path(__file__).parent / "data" / "symoden-pendulum-embed.pt")
    cm = ControlModel.learned(model, "pendulum")
    ctrl = SwingUpLQR(cm, u_max=2.0)
    truth = LQR(ControlModel.truth("pendulum"), u_max=2.0)
    np.testing.assert_allclose(ctrl.lqr.K, truth.K, rtol=0.02)     # measured: 0.4%
    res = run_episodes(ctrl, "pendulum", seeds=SEEDS[:3], u_max=2.0)
    _assert_swung_up(res, 2.0)


def test_the_pump_puts_a_learned_energy_back_in_joules(monkeypatch):
    # the committed task 4 SymODEN: its E is E_true / beta + c, beta = 12.8 (metrics.json).
    # Spong's pump carries E twice, so in the model's own units it pumps 1 / beta^2 as hard:
    # reproduced with the unit forced to 1, then fixed by the model's own energy unit
    run, = RUNS.glob("acrobot.symoden.*")
    beta = json.loads((run / "metrics.json").read_text())["learned"]["beta"]
    cm = ControlModel.learned(models.load(run / "model.pt"), "acrobot")
    assert ControlModel.truth("acrobot").energy_unit() == pytest.approx(1.0, abs=1e-12)
    assert 1.0 / cm.energy_unit() == pytest.approx(beta, rel=0.02)           # measured: 0.7%
    res = run_episodes(SwingUpLQR(cm, u_max=10.0), "acrobot", seeds=SEEDS[:3], u_max=10.0)
    _assert_swung_up(res, 10.0)
    monkeypatch.setattr(cm, "energy_unit", lambda: 1.0)
    stuck = run_episodes(SwingUpLQR(cm, u_max=10.0), "acrobot", seeds=SEEDS[:2], u_max=10.0)
    assert not stuck.reached.any()
    assert stuck.x[:, :, 0].min() > np.cos(0.2)             # cos q1: never leaves hanging


def test_pendulum_mppi_swings_up_at_u2():
    cm = ControlModel.truth("pendulum")
    res = run_episodes(MPPI(cm, u_max=2.0), "pendulum", seeds=range(4), u_max=2.0)
    _assert_swung_up(res, 2.0)


def test_mppi_with_the_lqr_catch_replans_only_the_states_not_caught():
    ctrl = MPPICatch(ControlModel.truth("pendulum"), u_max=2.0)
    replanned = []
    replan = ctrl.far.replan
    ctrl.far.replan = lambda x0, plan: (replanned.append(len(x0)), replan(x0, plan))[1]
    res = run_episodes(ctrl, "pendulum", seeds=range(4), u_max=2.0)
    _assert_swung_up(res, 2.0)
    steps, r = res.u.shape[1], ctrl.far.sizes["replan"]
    assert replanned[0] == 4                     # all pumping from hanging
    assert min(replanned) < 4                    # some caught while others pump
    assert len(replanned) < steps // r           # all caught: the replans stop before the end


def test_a_family_lacking_what_a_controller_needs_is_refused_before_any_step():
    naive = models.build("naive", tasks.get("pendulum-embed"), hidden=(16,))
    cm = ControlModel.learned(naive, "pendulum")
    with pytest.raises(ModelLacks, match="naive") as e:
        SwingUpLQR(cm, u_max=2.0)
    assert "\n" not in str(e.value)
    MPPI(cm, u_max=2.0)                           # MPC needs only the field: accepted
    with pytest.raises(TaskMismatch):             # a model of another task
        ControlModel.learned(models.build("naive", tasks.get("cartpole"), hidden=(16,)),
                             "pendulum")


class _Broken:
    """The true pendulum's swing-up, except that episode 1 gets NaN from t = 0.5 s, and episode
    2 a u beyond the limit (3 for 2) from t = 1 s."""

    def __init__(self):
        self.inner = SwingUpLQR(ControlModel.truth("pendulum"), u_max=2.0)
        self.k = 0

    def reset(self, n):
        self.inner.reset(n)
        self.k = 0

    def __call__(self, x):
        u = self.inner(x)
        if self.k >= 10:
            u[1] = np.nan
        if self.k >= 20:
            u[2] = 3.0
        self.k += 1
        return u


def test_a_nan_u_fails_its_episode_an_overlimit_one_is_clipped_and_the_others_go_on():
    res = run_episodes(_Broken(), "pendulum", seeds=range(3), u_max=2.0)
    assert list(res.reached) == [True, False, False]
    assert "non-finite" in res.failure[1] and res.failure[0] == res.failure[2] == ""
    assert np.isnan(res.x[1, 11:]).all() and np.isfinite(res.x[1, :11]).all()
    # 2 N m held from t = 1 s on: clipped, never failed, and it never gets up
    assert np.isfinite(res.x[2]).all() and res.clipped_fraction[2] > 0.8
    np.testing.assert_array_equal(res.u[2, 20:], 2.0)
