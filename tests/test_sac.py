"""The control benchmark's model-free row (symoden_bench.closedloop.sac): Stable-Baselines3's
SAC trained on a swing-up scenario's gymnasium id, its folder, and its policy scored as a cell by
the same loop, limits and rule as every model's controller."""

import dataclasses
import json

import numpy as np
import pytest

from symoden_bench.closedloop import cells, sac, scenarios, table

SHORT = dataclasses.replace(scenarios.get("pendulum-swingup-u2"), name="short-u2",
                            options={"u_max": 2.0, "time_limit": 1.0})
"""The pendulum's swing-up at |u| <= 2 cut to 1 s (20 steps): for the machinery."""


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(scenarios.SCENARIOS, SHORT.name, SHORT)
        root = tmp_path_factory.mktemp("sac")
        folder = sac.train(SHORT.name, root / SHORT.name, steps=150, progress=False)
        yield folder


def test_a_sac_folder_records_what_it_trained_on(trained):
    cfg = json.loads((trained / "config.json").read_text())["config"]
    assert (cfg["scenario"], cfg["task"], cfg["steps"], cfg["episode_steps"]) == (
        "short-u2", "pendulum-embed", 150, 20)
    assert json.loads((trained / "status.json").read_text())["status"] == "finished"
    ep = sac.episodes(trained)
    # the gymnasium id ends each episode at the scenario's 20 steps: 7 whole ones in 150
    assert list(ep["length"]) == [20] * 7 and ep["steps"][-1] == 140
    assert ((0 <= ep["return"]) & (ep["return"] <= 20)).all()         # rewards in [0, 1]
    assert (trained / "learning-curve.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="is not empty"):
        sac.train(SHORT.name, trained, steps=10)
    with pytest.raises(ValueError, match="steps must be an integer in 1 ... 200000"):
        sac.train(SHORT.name, trained.parent / "more", steps=300_000)


def test_the_policy_is_scored_as_a_cell_with_the_same_rule_and_limits(trained, monkeypatch):
    monkeypatch.setitem(scenarios.SCENARIOS, SHORT.name, SHORT)
    found = cells.find_models(store=None, fully_actuated=None, sac=trained.parent)
    mr = found[SHORT.name, "sac"]
    assert mr.file == trained / "sac.zip"
    cell = cells.run_cell(SHORT, "sac", "policy", mr.load(), n=3)
    assert tuple(cell.row) == cells.ROW_KEYS and cell.row["n"] == 3
    assert cell.extra["env_steps"] == 150
    # its actions are the policy's own, inside the limit (the loop clips none of them)
    assert np.abs(cell.episodes.u).max() <= 2.0 and cell.extra["clipped_fraction"] == 0.0
    assert np.isnan(cell.path["err"]).all()               # no model to predict the path with
    # the planner offers sac on swing-ups only, and says where a missing policy would be
    todo, skipped = table.plan([SHORT.name, "pendulum-swingup"], ["sac"], store=None)
    assert todo == [] and [(c["scenario"], c["why"]) for c in skipped] == [
        (SHORT.name, "missing"), ("pendulum-swingup", "refused")]
    assert "symoden-bench sac --scenario short-u2" in skipped[0]["reason"]


def test_without_the_rl_extra_the_row_says_what_to_install_in_one_line(monkeypatch, tmp_path):
    import importlib.util
    find = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "shimmy" else find(name, *a))
    with pytest.raises(ImportError, match=r'needs shimmy: pip install .*"\.\[rl\]"') as e:
        sac.train("pendulum-swingup-u2", tmp_path / "sac", steps=10)
    assert "\n" not in str(e.value) and not (tmp_path / "sac").exists()   # nothing made


def test_a_learned_model_of_each_swing_up_trains_on_6080_transitions():
    # the paper's table: 64 initial conditions x 5 constant controls x 19 steps of 20 points
    for name in ("pendulum-swingup-u2", "cartpole-swingup", "acrobot-swingup"):
        assert sac.learned_transitions(scenarios.get(name).model_task) == 64 * 5 * 19 == 6080


def test_steps_to_90_percent_is_where_20_episodes_in_a_row_first_average_it(tmp_path):
    # 20 episodes of return 0, then 20 of return 10, each 10 steps: the window ending at episode
    # j (0-based) averages 10 (j - 19) / 20, first >= 9 at j = 37, after 38 x 10 steps
    rows = "\n".join(f"{0.0 if i < 20 else 10.0},10,{i}" for i in range(40))
    (tmp_path / "monitor.monitor.csv").write_text(f"#{{}}\nr,l,t\n{rows}\n")
    assert sac.steps_to(sac.episodes(tmp_path)) == 380
    assert sac.steps_to(sac.episodes(tmp_path), fraction=1.0) == 400
    (tmp_path / "monitor.monitor.csv").write_text("#{}\nr,l,t\n" + rows[:rows.index("\n")])
    assert sac.steps_to(sac.episodes(tmp_path)) is None                               # fewer than 20


def test_the_report_sets_the_policys_steps_beside_a_learned_models_data(trained, tmp_path):
    from symoden_bench.closedloop import page
    ep = sac.episodes(trained)
    model = {"store": str(trained.parent), "run": trained.name, "sha256": "-"}
    row = {"scenario": SHORT.name, "family": "sac", "controller": "policy", "n": 3, "reached": 1,
           "held": 0, "mean_return": 4.0}
    truth = dict(row, family="truth", controller="swingup-lqr", held=3, mean_return=12.5)
    cells_ = [{"key": (SHORT.name, "sac", "policy"), "row": row, "extra": {"env_steps": 150},
               "spec": {"model": model}},
              {"key": (SHORT.name, "truth", "swingup-lqr"), "row": truth, "extra": {},
               "spec": {"model": None}}]
    parts = page.model_free(tmp_path, cells_, tmp_path)
    (headers, rows, _), = [p[1] for p in parts if p[0] == "table"]
    got = dict(zip(headers, rows[0]))
    assert (got["environment steps"], got["a learned model's transitions"], got["ratio"]) == (
        "150", "6,080", "0.025x")                                 # 150 / 6,080
    assert got["to 90% of its final return"] == "-"                  # 7 episodes: under 20
    assert (got["held"], got["mean return"]) == ("0/3", "4.0")
    assert float(got["training's last 20 returns"]) == pytest.approx(ep["return"][-20:].mean(),
                                                                     abs=0.05)
    (_, png), = [p[1] for p in parts if p[0] == "figure"]
    assert png == tmp_path / "sac-learning-curves.png" and png.read_bytes()[:4] == b"\x89PNG"
    assert page.model_free(tmp_path, cells_[1:], tmp_path) == []     # no policy, no section
