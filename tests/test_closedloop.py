"""Closed-loop control (symoden_bench.closedloop) in the MuJoCo loop of symoden_bench.envs: one
scenario registry, energy shaping that a learned model's scale beta cannot break, one episode
loop that clips every command to the actuator limit and scores reached and held, and one
function that records a run's control result."""

import json
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch

from symoden_bench import models, tasks
from symoden_bench.closedloop import (ControlModel, EnergyShaping, ModelLacks, record,
                                      run_episodes, scenarios)
from symoden_bench.closedloop.model import wrap
from tests.truth import true_symoden

CHECKPOINT = Path(__file__).parent / "data" / "symoden-pendulum-embed.pt"


def test_one_registry_names_every_scenario_and_derives_its_maps():
    paper = scenarios.tagged("paper")
    assert paper == ("pendulum-swingup", "cartpole-fa-upright", "acrobot-fa-upright")
    assert set(scenarios.tagged("swingup")) == {"pendulum-swingup-u2", "cartpole-swingup",
                                                "acrobot-swingup"}
    assert scenarios.tagged("paper", "swingup") == ()
    # the learning task of each scenario comes from its environment, not from a hand-kept map
    assert {n: scenarios.get(n).model_task for n in paper} == {
        "pendulum-swingup": "pendulum-embed", "cartpole-fa-upright": "cartpole-fa",
        "acrobot-fa-upright": "acrobot-fa"}
    assert scenarios.of_task("acrobot-fa") == "acrobot-fa-upright"
    assert scenarios.of_task("pendulum-qp") is None
    with pytest.raises(KeyError, match="unknown scenario 'double-pendulum'; known: pendulum"):
        scenarios.get("double-pendulum")


@pytest.mark.parametrize("name", scenarios.tagged("paper"))
def test_the_true_models_law_holds_each_paper_scenario_from_its_start(name):
    ep = record.run_scenario(name)
    assert ep.reached[0] and ep.held[0], ep.failure
    assert ep.failure == [""] and ep.clipped_fraction[0] == 0.0
    s = scenarios.get(name)
    assert ep.x.shape[1] == ep.steps[0] + 1 == round(s.options["time_limit"] / ep.dt) + 1


def _rescaled(model, k: float):
    """The same SymODEN with M^-1 times k, V and g over k (V shifted by 1): the same field,
    beta times k."""

    class Scaled(torch.nn.Module):
        def __init__(self, net, c, offset=0.0):
            super().__init__()
            self.net, self.c, self.offset = net, c, offset

        def forward(self, y):
            return self.c * self.net(y) + self.offset

    import copy
    m = copy.deepcopy(model)
    m.M_inv_net = Scaled(m.M_inv_net, k)
    m.V_net = Scaled(m.V_net, 1.0 / k, 1.0)
    m.g_net = Scaled(m.g_net, 1.0 / k)
    return m


def test_the_default_law_swings_the_learned_pendulum_up_whatever_its_beta():
    """The learned checkpoint (beta = 3.6) and the same model rescaled to beta = 0.36 (the
    paper's model had 0.357): the same field, and under the scenario's own law, no gain set by
    hand, both swing the true pendulum up and hold it there, as the true model does. (Damping
    on dq/dt, the law before, acted as K_d beta: 0/20 at beta = 3.45.)"""
    from symoden_bench import metrics
    task = tasks.get("pendulum-embed")
    model = models.load(CHECKPOINT).double()
    small = _rescaled(model, 0.1)
    betas = [metrics.learned_functions(m, task)["beta"] for m in (model, small)]
    assert 3 < betas[0] < 4 and 0.3 < betas[1] < 0.4
    x = torch.tensor(task.observe(np.array([[0.3], [2.0]]), np.array([[1.0], [-2.0]])))
    u = torch.tensor([[0.5], [-1.0]], dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(small(x, u), model(x, u), rtol=1e-9, atol=1e-9)
    for m, beta in zip((model, small), betas):
        # the law's energy unit is the model's own estimate of 1 / beta, from its input's power
        assert ControlModel.learned(m, "pendulum").unit * beta == pytest.approx(1.0, rel=0.05)
        ep = record.run_scenario("pendulum-swingup", model=m)
        assert ep.held[0], (ep.failure, ep.time_to_target_s)
        assert ep.peak_abs_u[0] > 2.0          # beyond every control the training saw


def test_energy_shaping_is_blind_to_the_scale_beta(rng):
    """The true M^-1, V, g rescaled by beta give the true law's u to round-off (K_d on the
    model's own p; K_p scaled by its energy unit), and the analytic law is the paper's:
    u = 2 dV/dq - 3 dq/dt for the pendulum (g = 1, M = 1/3, K_d = 9 on p)."""
    task = tasks.get("pendulum-embed")
    model = true_symoden(task)
    M, V, g = model.M_inv_net.fn, model.V_net.fn, model.g_net.fn
    beta = 0.357
    model.M_inv_net.fn = lambda y: beta * M(y)
    model.V_net.fn = lambda y: V(y) / beta + 1.0
    model.g_net.fn = lambda y: g(y) / beta
    q = rng.uniform(-np.pi, np.pi, (16, 1))
    v = rng.uniform(-3, 3, (16, 1))
    law = {**scenarios.get("pendulum-swingup").law, "K_p": np.eye(1), "q_target": (np.pi,)}
    learned = EnergyShaping(ControlModel.learned(model, "pendulum"), **law)
    truth = EnergyShaping(ControlModel.truth("pendulum"), **law)
    assert learned.s == pytest.approx(1 / beta, rel=1e-6)
    np.testing.assert_allclose(learned.control(q, v), truth.control(q, v), rtol=1e-8, atol=1e-8)
    paper = EnergyShaping(ControlModel.truth("pendulum"), **scenarios.get("pendulum-swingup").law)
    np.testing.assert_allclose(paper.control(q, v), 2 * 5 * np.sin(q) - 3 * v, atol=1e-12)


def test_a_command_beyond_the_actuator_limit_is_clipped_not_failed():
    """The loop applies min(max(u, -u_max), u_max) for every controller; before, a command over
    the limit failed the episode at its first step."""

    class Push:
        def __call__(self, x):
            return np.full((len(x), 1), 100.0)              # 10 times the pendulum's limit

    ep = run_episodes(Push(), "pendulum", "swingup", seeds=(0, 1), time_limit=1.0)
    assert ep.failure == ["", ""] and (ep.steps == 20).all()
    np.testing.assert_array_equal(ep.u, np.full((2, 20, 1), 10.0))
    np.testing.assert_array_equal(ep.clipped_fraction, [1.0, 1.0])
    # and energy shaping with a gain that asks far beyond the acrobot's limits is limited too
    cm = ControlModel.truth("acrobot-fa")
    s = scenarios.get("acrobot-fa-upright")
    hard = run_episodes(EnergyShaping(cm, **{**s.law, "K_d": 200.0}), s.domain, s.env_task,
                        seeds=(0,), **{**s.options, "time_limit": 2.0})
    assert hard.failure == [""] and hard.clipped_fraction[0] > 0
    assert (np.abs(hard.u[0]) <= np.array([10.0, 40.0]) + 1e-12).all()


def test_an_episode_that_breaks_a_rule_stops_there_with_its_reason():
    class Shove:
        def __call__(self, x):
            return np.tile([[10.0, 0.0]], (len(x), 1))

    ep = run_episodes(Shove(), "cartpole-fa", "upright", seeds=(0,), q0=(1.0, 0.0),
                      init_noise=0.0)
    assert ep.failure[0].startswith("out of the task's range at t = ")
    k = int(ep.steps[0])
    assert 0 < k < ep.u.shape[1] and not ep.reached[0] and not ep.held[0]
    assert np.isfinite(ep.x[0, :k + 1]).all() and np.isnan(ep.x[0, k + 1:]).all()

    class Broken:
        def __call__(self, x):
            return np.full((len(x), 1), np.nan)

    nan = run_episodes(Broken(), "pendulum", "swingup", seeds=(0,), time_limit=1.0)
    assert nan.failure == ["non-finite u at t = 0.00 s"] and nan.steps[0] == 0


def test_the_loop_steps_the_true_system_as_mujoco_does():
    """The episode's states under its applied u are MuJoCo's own rollout of the same controls."""
    s = scenarios.get("pendulum-swingup")
    ep = record.run_scenario(s.name)
    task = tasks.get(s.model_task)
    q_true, v_true = task.sys.simulate(np.array([s.options["q0"]]), np.zeros((1, 1)),
                                       ep.u[:, :60], 60, task.dt)
    q, v = task.unobserve(ep.x[0, :61])
    np.testing.assert_allclose(wrap(q - q_true[0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(v, v_true[0], atol=1e-12)


def test_bad_input():
    with pytest.raises(ModelLacks, match="fully actuated system; cartpole has nu = 1"):
        EnergyShaping(ControlModel.truth("cartpole"), K_d=1.0)
    naive = models.build("naive", tasks.get("pendulum-embed"))
    with pytest.raises(ModelLacks, match="energy shaping needs an energy .* 'naive' model"):
        EnergyShaping(ControlModel.learned(naive, "pendulum"), K_d=1.0)
    with pytest.raises(ValueError, match="K_d must be a finite number >= 0"):
        record.run_scenario("pendulum-swingup", K_d=-1.0)
    with pytest.raises(ValueError, match="unknown gain"):
        record.run_scenario("pendulum-swingup", damping_on="v")
    with pytest.raises(ValueError, match="unknown domain 'double'"):
        ControlModel.truth("double")


def test_a_ghost_that_blows_up_stops_where_it_did():
    q = np.array([[0.1, 0.2], [0.3, 0.4], [np.nan, 1.0], [np.inf, 2.0], [5.0, 6.0]])
    held = record.hold_last_finite(q, q0=(9.0, 9.0))
    np.testing.assert_array_equal(held[:2], q[:2])
    np.testing.assert_array_equal(held[2:], np.tile(q[1], (3, 1)))   # later finite rows too
    assert np.isnan(q[2, 0])                                         # the input is left alone
    np.testing.assert_array_equal(record.hold_last_finite(np.full((3, 2), np.nan), (9.0, 8.0)),
                                  np.tile([9.0, 8.0], (3, 1)))
    finite = np.arange(6.0).reshape(3, 2)
    assert record.hold_last_finite(finite, (0.0, 0.0)) is finite


def test_an_angle_one_turn_round_is_drawn_against_that_turn():
    from symoden_bench.plots import nearest_turn
    # the acrobot's q2 settling at -2 pi is on target (0); x of a cartpole is not an angle
    np.testing.assert_allclose(nearest_turn((np.pi, 0.0), (np.pi + 0.01, -6.27), (True, True)),
                               (np.pi, -2 * np.pi))
    np.testing.assert_allclose(nearest_turn((0.0, 0.0), (7.0, 6.2), (False, True)),
                               (0.0, 2 * np.pi))


def test_record_writes_a_runs_control_result_in_one_call(tmp_path):
    from symoden_bench import store
    ep = record.run_scenario("pendulum-swingup")
    summary = record.record(ep, "pendulum-swingup", run_dir=tmp_path, plot=True)
    name = "pendulum-swingup"
    assert summary["path"] == str(store.control_json(tmp_path, name))
    saved = json.loads(store.control_json(tmp_path, name).read_text())
    assert saved["success"] is saved["held"] is saved["reached"] is True
    assert saved["law"] == {"K_d": 9.0, "a": -1.0} and record.law_text(saved) == "K_d = 9 on p"
    assert saved["return"] == pytest.approx(ep.returns[0]) and saved["failure"] is None
    assert store.control_plot(tmp_path, name).read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="give run_dir"):
        record.record(ep, "pendulum-swingup", plot=True)
    record.record_error(tmp_path, name, ModelLacks("no energy"))
    assert json.loads(store.control_json(tmp_path, name).read_text()) == {
        "success": False, "error": "ModelLacks: no energy"}
    # a summary written before the law was recorded reads as it did
    assert record.law_text({"K_d": 3.0, "damping_on": "v"}) == "K_d = 3 on dq/dt"


def test_one_scenario_class_and_one_home_for_the_success_rule():
    """Facts of the code: the package defines one Scenario class, the success rule's constants
    have one home (symoden_bench.envs.success), and control.py and controllers/ are gone."""
    import ast
    import symoden_bench
    root = Path(symoden_bench.__file__).parent
    defined = {}
    for f in root.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ClassDef):
                defined.setdefault(node.name, []).append(str(f.relative_to(root)))
            if isinstance(node, ast.Assign):
                for t in node.targets:
                    if isinstance(t, ast.Name) and t.id in ("TILT_TOL", "SPEED_TOL", "HOLD_S"):
                        defined.setdefault(t.id, []).append(str(f.relative_to(root)))
    assert defined["Scenario"] == ["closedloop/scenarios.py"]
    for name in ("TILT_TOL", "SPEED_TOL", "HOLD_S"):
        assert defined[name] == ["envs/success.py"], name
    assert [f.name for f in fields(scenarios.Scenario)][:3] == ["name", "domain", "env_task"]
    assert not (root / "control.py").exists() and not list(root.glob("controllers/*.py"))
