"""Energy-shaping control in the MuJoCo loop (the environments of symoden_bench.envs): the
analytic controllers reach the paper's targets, a controller synthesised from a trained SymODEN
swings the pendulum up once its gain allows for the unobservable scale beta, damping on p is
blind to beta, and one function records a run's control result."""

import json
from pathlib import Path

import numpy as np
import pytest

from symoden_bench import control, models, tasks
from tests.truth import true_symoden

CHECKPOINT = Path(__file__).parent / "data" / "symoden-pendulum-embed.pt"


@pytest.mark.parametrize("name", sorted(control.SCENARIOS))
def test_analytic_controller_reaches_the_target(name):
    s = control.SCENARIOS[name]
    run = control.run_scenario(name)
    err = control.wrap(run.q[-1] - np.array(s.q_target))
    err = np.where(tasks.get(s.task).sys.angular, err, run.q[-1] - np.array(s.q_target))
    assert np.abs(err).max() < s.tol and np.abs(run.v[-1]).max() < s.tol
    assert run.summary["success"] and run.summary["time_to_target_s"] < s.steps * 0.05
    assert run.q.shape == (s.steps + 1, len(s.q0)) and run.u.shape[0] == s.steps


def test_learned_symoden_swings_the_pendulum_up_once_its_beta_is_taken_into_the_gain():
    """With damping on dq/dt a learned law's K_d acts as K_d * beta: the checkpoint's beta = 3.6
    turns the paper's K_d = 3 into 10.8, which holds the pendulum near hanging for the 10 s;
    K_d = 3 / beta on dq/dt (the true 3) swings it up, beyond every control the training saw."""
    from symoden_bench import metrics
    model = models.load(CHECKPOINT)
    beta = metrics.learned_functions(model, tasks.get("pendulum-embed"))["beta"]
    assert 3 < beta < 4
    overdamped = control.run_scenario("pendulum-swingup", model=model)
    assert not overdamped.summary["success"] and overdamped.summary["peak_abs_u"] < 2
    run = control.run_scenario("pendulum-swingup", model=model, K_d=3.0 / beta)
    assert run.summary["success"], run.summary
    assert abs(control.wrap(run.q[-1, 0] - np.pi)) < 0.05
    assert run.summary["peak_abs_u"] > 2.0          # beyond every control the training saw


def test_damping_on_p_is_blind_to_the_scale_beta_and_on_dq_dt_scales_by_it(rng):
    """A model whose M^-1, V, g are the truth rescaled by beta (what velocity data allow) gives
    the analytic controller's u exactly with damping on p; with damping on dq/dt its K_d acts as
    K_d * beta."""
    task = tasks.get("pendulum-embed")
    model = true_symoden(task)
    M, V, g = model.M_inv_net.fn, model.V_net.fn, model.g_net.fn
    beta = 0.357
    model.M_inv_net.fn = lambda y: beta * M(y)
    model.V_net.fn = lambda y: V(y) / beta + 1.0
    model.g_net.fn = lambda y: g(y) / beta
    q = rng.uniform(-np.pi, np.pi, (16, 1))
    v = rng.uniform(-3, 3, (16, 1))
    on_p = {"K_d": 9.0, "a": -1.0, "damping_on": "p"}
    np.testing.assert_allclose(control.learned_controller(model, task, **on_p)(q, v),
                               control.analytic_controller(task.sys, **on_p)(q, v),
                               rtol=1e-10, atol=1e-10)
    law = control.SCENARIOS["pendulum-swingup"].law
    assert (law["K_d"], law["damping_on"]) == (3.0, "v")
    scaled = {**law, "K_d": law["K_d"] * beta}
    np.testing.assert_allclose(control.learned_controller(model, task, **law)(q, v),
                               control.analytic_controller(task.sys, **scaled)(q, v),
                               rtol=1e-10, atol=1e-10)
    # the analytic law is the paper's: u = 2 dV/dq - 3 qdot for the pendulum (g = 1)
    analytic = control.analytic_controller(task.sys, **law)
    np.testing.assert_allclose(analytic(q, v), 2 * 5 * np.sin(q) - 3 * v, atol=1e-12)


def test_bad_input():
    with pytest.raises(ValueError, match="fully actuated system; cartpole has nu = 1"):
        control.analytic_controller(tasks.get("cartpole").sys, K_d=1.0)
    with pytest.raises(ValueError, match="'naive' exposes no V or g"):
        control.learned_controller(models.build("naive", tasks.get("pendulum-embed")),
                                   tasks.get("pendulum-embed"), K_d=1.0)
    with pytest.raises(KeyError, match="unknown scenario"):
        control.run_scenario("double-pendulum")
    s = tasks.get("pendulum-embed").sys
    with pytest.raises(FloatingPointError, match="non-finite u"):
        control.run_closed_loop(s, lambda q, v: np.full((1, 1), np.nan), (0.1,), (0.0,), 5, 0.05,
                                (np.pi,))
    with pytest.raises(FloatingPointError, match="diverged at step 0"):   # MuJoCo would drop it
        control.run_closed_loop(s, lambda q, v: np.full((1, 1), 1e12), (0.1,), (0.0,), 5, 0.05,
                                (np.pi,))


def test_actuator_limit_is_respected():
    run = control.run_scenario("pendulum-swingup", u_limit=2.0)
    assert np.abs(run.u).max() <= 2.0 + 1e-12


def test_a_ghost_that_blows_up_stops_where_it_did():
    q = np.array([[0.1, 0.2], [0.3, 0.4], [np.nan, 1.0], [np.inf, 2.0], [5.0, 6.0]])
    held = control.hold_last_finite(q, q0=(9.0, 9.0))
    np.testing.assert_array_equal(held[:2], q[:2])
    np.testing.assert_array_equal(held[2:], np.tile(q[1], (3, 1)))   # later finite rows too
    assert np.isnan(q[2, 0])                                         # the input is left alone
    np.testing.assert_array_equal(control.hold_last_finite(np.full((3, 2), np.nan), (9.0, 8.0)),
                                  np.tile([9.0, 8.0], (3, 1)))
    finite = np.arange(6.0).reshape(3, 2)
    assert control.hold_last_finite(finite, (0.0, 0.0)) is finite


def test_damping_can_be_given_on_p_or_on_dq_dt():
    """The pendulum's default, the paper's K_d = 3 on dq/dt, is K_d = 9 on p (M = m l^2 = 1/3): the
    same closed loop to round-off; the summary says which damping ran."""
    on_v = control.run_scenario("pendulum-swingup")
    on_p = control.run_scenario("pendulum-swingup", K_d=9.0, damping_on="p")
    np.testing.assert_allclose(on_v.q, on_p.q, atol=1e-9)
    assert (on_v.summary["K_d"], on_v.summary["damping_on"]) == (3.0, "v")
    assert (on_p.summary["K_d"], on_p.summary["damping_on"]) == (9.0, "p")
    assert control.result_name("pendulum-swingup", on_p.summary) == \
        "pendulum-swingup-damping-p-Kd9"
    weak = control.run_scenario("pendulum-swingup", K_d=0.0)     # no damping: it never settles
    assert not weak.summary["success"]
    with pytest.raises(ValueError, match="K_d must be a finite number >= 0"):
        control.run_scenario("pendulum-swingup", K_d=-1.0)
    with pytest.raises(ValueError, match="'p' or 'v'"):
        control.run_scenario("pendulum-swingup", damping_on="q")


def test_an_angle_one_turn_round_is_drawn_against_that_turn():
    from symoden_bench.plots import nearest_turn
    # the acrobot's q2 settling at -2 pi is on target (0); x of a cartpole is not an angle
    np.testing.assert_allclose(nearest_turn((np.pi, 0.0), (np.pi + 0.01, -6.27), (True, True)),
                               (np.pi, -2 * np.pi))
    np.testing.assert_allclose(nearest_turn((0.0, 0.0), (7.0, 6.2), (False, True)),
                               (0.0, 2 * np.pi))


def test_the_closed_loop_steps_the_environment_and_stops_at_its_rules():
    """run_closed_loop drives `symoden_bench.envs` (one way to step the true system): the same
    states as MuJoCo's own rollout under the same controls, and a cart pushed off the rail ends
    it with an error naming the step."""
    s = control.SCENARIOS["pendulum-swingup"]
    task = tasks.get(s.task)
    run = control.run_closed_loop(task.sys, control.analytic_controller(task.sys, **s.law),
                                  s.q0, s.v0, 60, task.dt, s.q_target)
    q, v = task.sys.simulate(np.array([s.q0]), np.array([s.v0]), run.u[None], 60, task.dt)
    np.testing.assert_allclose(run.q, q[0], atol=1e-12)
    np.testing.assert_allclose(run.v, v[0], atol=1e-12)
    fa = tasks.get("cartpole-fa").sys
    with pytest.raises(RuntimeError, match=r"ended at step \d+ .*range \(\|x\| <= 2.4 m\)"):
        control.run_closed_loop(fa, lambda q, v: np.array([[10.0, 0.0]]), (1.0, 0.0),
                                (0.0, 0.0), 400, 0.02, (0.0, 0.0))


def test_record_writes_a_runs_control_result_in_one_call(tmp_path):
    from symoden_bench import store
    result = control.run_scenario("pendulum-swingup", K_d=9.0, damping_on="p")
    summary = control.record(result, "pendulum-swingup", run_dir=tmp_path, plot=True)
    name = "pendulum-swingup-damping-p-Kd9"                # not the scenario's own damping
    assert summary["path"] == str(store.control_json(tmp_path, name))
    assert json.loads(store.control_json(tmp_path, name).read_text())["success"] is True
    assert store.control_plot(tmp_path, name).read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="give run_dir"):
        control.record(result, "pendulum-swingup", plot=True)
    control.record_error(tmp_path, "pendulum-swingup", FloatingPointError("diverged at step 3"))
    assert json.loads(store.control_json(tmp_path, "pendulum-swingup").read_text()) == {
        "success": False, "error": "FloatingPointError: diverged at step 3"}


def test_the_committed_fully_actuated_cartpole_symoden_brings_the_true_cartpole_upright():
    # the control benchmark's task 5 model (docs/results/control-models) under the scenario's own
    # law, K_d = 2 on dq/dt (its beta, 0.97, makes that 1.94 in true units): from
    # (x, phi) = (1 m, 2 rad) to upright with the cart at the centre, as the analytic law does
    model = models.load(Path(__file__).parents[1] / "docs" / "results" / "control-models"
                        / "cartpole-fa-symoden" / "model.pt")
    run = control.run_scenario("cartpole-fa-upright", model=model)
    truth = control.run_scenario("cartpole-fa-upright")
    assert run.summary["success"], run.summary
    assert run.summary["time_to_target_s"] < truth.summary["time_to_target_s"] + 1.0  # 3.92, 4.4
