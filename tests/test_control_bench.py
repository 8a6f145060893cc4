"""The control benchmark (symoden_bench.closedloop.cells, .cellstore and .table): a cell's row,
the Wilson interval, refusals before any step, the model's error along the executed path, cells as
records of a results store (resume, damage, workers), the report's video grid, and the command
line."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from symoden_bench import models, store, tasks
from symoden_bench.cli import main
from symoden_bench.closedloop import ModelLacks, TaskMismatch, cells, scenarios, table
from symoden_bench.closedloop import page as bench_report
from symoden_bench.train import TrainConfig

CHECKPOINT = Path(__file__).parent / "data" / "symoden-pendulum-embed.pt"
SHORT = dataclasses.replace(scenarios.SCENARIOS["pendulum-swingup-u2"], name="short",
                            options={"u_max": 2.0, "time_limit": 1.0})
"""The pendulum scenario cut to 1 s (20 steps): enough for the machinery, not a swing-up."""


def _fake_run(root: Path, family: str, model, seed: int = 0) -> Path:
    if not (root / "store.json").exists():
        store.open_store(root)
    d = root / "runs" / f"pendulum-embed.{family}.s{seed}"
    d.mkdir(parents=True)
    cfg = dataclasses.asdict(TrainConfig(task="pendulum-embed", model=family, seed=seed))
    (d / "config.json").write_text(json.dumps({"config": cfg}))
    (d / "status.json").write_text(json.dumps({"status": "finished"}))
    (d / "history.json").write_text("{}")
    if isinstance(model, Path):
        shutil.copy(model, d / "model.pt")
    else:
        models.save(model, d / "model.pt")
    store.write_result(d, {"id": d.name, "status": "finished"})    # a finished run of a store
    return d


def test_wilson_interval_is_the_score_interval():
    for k, n in [(0, 20), (19, 20), (20, 20), (7, 13)]:
        lo, hi = cells.wilson(k, n)
        p, z = k / n, 1.959963984540054
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        assert (lo, hi) == pytest.approx((centre - half, centre + half), abs=1e-12)
        assert 0 <= lo <= p <= hi <= 1
    assert cells.wilson(20, 20)[1] == pytest.approx(1.0) and cells.wilson(0, 20)[0] == 0.0


def test_a_cell_row_has_exactly_the_schema_and_the_truths_path_error_is_the_integrators():
    cell = cells.run_cell("pendulum-swingup-u2", "truth", "swingup-lqr", n=3,
                          support=cells.TrainingSupport("pendulum-embed"))
    r = cell.row
    assert tuple(r) == cells.ROW_KEYS
    assert isinstance(r["reached"], int) and r["reached"] == r["held"] == 3 and r["n"] == 3
    assert r["reached_ci"][0] < 1 and r["model_run"] is None
    assert 0 < r["mean_return"] < 200                    # rewards in [0, 1] over 200 steps
    assert 2.0 < r["median_time_to_target_s"] < 10 and r["median_peak_abs_u"] <= 2.0 + 1e-12
    # the truth's one-step prediction is RK4 at dt against MuJoCo's RK4 at dt / 4
    err = cell.path["err"]
    assert err.shape == (3, 200) and np.nanmax(err) < 1e-6
    # the swing-up leaves the training data for part of its path (the fast pass over the top)
    assert 0 < cell.extra["outside_fraction"] < 0.5


def test_medians_are_null_where_nothing_succeeded():
    # no swing-up at |u| <= 2 takes less than 2 s: none succeeds in a 1 s episode
    cell = cells.run_cell(SHORT, "truth", "mppi-lqr", n=2)
    assert cell.row["reached"] == cell.row["held"] == 0
    assert cell.row["median_time_to_target_s"] is None and cell.row["median_effort"] is None
    assert cell.row["reached_ci"][0] == cell.row["held_ci"][0] == 0.0


def test_refused_before_any_step_with_one_line():
    naive = models.build("naive", tasks.get("pendulum-embed"), hidden=(8,))
    with pytest.raises(ModelLacks, match="naive") as e:
        cells.run_cell(SHORT, "naive", "swingup-lqr", naive, n=2)
    assert "\n" not in str(e.value)
    other = models.build("symoden", tasks.get("cartpole"))
    with pytest.raises(TaskMismatch, match="another task") as e:
        cells.run_cell(SHORT, "symoden", "swingup-lqr", other, n=2)
    assert "\n" not in str(e.value)
    with pytest.raises(cells.BenchError, match="not one of scenario"):
        cells.run_cell("pendulum-swingup", "truth", "mppi-lqr", n=2)


def test_a_family_without_energy_is_refused_with_or_without_a_model(tmp_path):
    # a missing model must not hide that the family could never run the controller
    todo, skipped = table.plan(["cartpole-swingup"], ["geometric", "symoden"], ["swingup-lqr"],
                               store=tmp_path / "empty")
    assert todo == []
    why = {c["family"]: c["why"] for c in skipped}
    assert why == {"geometric": "refused", "symoden": "missing"}


def test_a_family_without_an_input_is_refused_on_every_controller(tmp_path):
    # HNN's field has no u: it was reported 'missing' (a model to train), which no model can fix
    todo, skipped = table.plan(["pendulum-swingup-u2"], ["hnn"], store=tmp_path / "empty")
    assert todo == [] and len(skipped) == 1
    assert skipped[0]["why"] == "refused" and "no input for u" in skipped[0]["reason"]


def test_video_grid_has_one_tile_per_attempt(tmp_path):
    ran = [cells.run_cell(SHORT, "truth", c, n=1) for c in ("swingup-lqr", "mppi-lqr")]
    path = bench_report.grid_video([c.trace() for c in ran], tmp_path / "grid.mp4")
    frames = iio.imread(path, index=None)
    w, h = bench_report.TILE
    assert frames.shape[:3] == (21, h, 2 * w)
    left, right = frames[:, :, :w].astype(float), frames[:, :, w:].astype(float)
    assert np.abs(left - right).mean() > 0.1            # two attempts, two pictures


def test_the_fully_actuated_models_are_found_after_the_store(tmp_path):
    # the benchmark's own seed-0 runs of the tasks the store does not train; a given run
    # replaces one, a run of another seed is no reference
    fa = _fake_run(tmp_path / "fa", "symoden", CHECKPOINT)
    _fake_run(tmp_path / "fa", "naive", CHECKPOINT, seed=1)
    found = cells.find_models(store=None, fully_actuated=tmp_path / "fa" / "runs", sac=None)
    assert list(found) == [("pendulum-embed", "symoden")]
    assert found["pendulum-embed", "symoden"].path == fa and found[
        "pendulum-embed", "symoden"].reference
    given = _fake_run(tmp_path / "given", "symoden", CHECKPOINT)
    found = cells.find_models(store=None, runs=[given], fully_actuated=tmp_path / "fa" / "runs",
                              sac=None)
    assert found["pendulum-embed", "symoden"].path == given
    assert not found["pendulum-embed", "symoden"].reference


def _cells(out) -> dict:
    """The report's control cells of the store ``out``, by (scenario, family, controller)."""
    got = json.loads((out / "report" / "results.json").read_text())["control_cells"]
    return {(c["scenario"], c["family"], c["controller"]): c for c in got["cells"]}, got


def test_command_line_writes_cells_into_a_store_and_its_report(tmp_path, capsys):
    results = tmp_path / "store"
    sym = _fake_run(results, "symoden", CHECKPOINT)
    _fake_run(results, "naive", models.build("naive", tasks.get("pendulum-embed"), hidden=(8,)))
    _fake_run(results, "unstructured", CHECKPOINT, seed=1)      # not seed 0: not a reference
    out = tmp_path / "out"
    rc = main(["control-bench", "--scenarios", "pendulum-swingup-u2", "--families", "truth",
               "symoden,naive,unstructured", "--controllers", "swingup-lqr", "--n", "2",
               "--store", str(results), "--no-video", "--quiet", "--out", str(out)])
    assert rc == 0
    assert (out / "store.json").is_file()                # a results store, of two cell records
    ids = sorted(d.name for d in (out / "runs").iterdir())
    assert [i.rsplit(".", 1)[0] for i in ids] == ["pendulum-swingup-u2.symoden.swingup-lqr.n2",
                                                  "pendulum-swingup-u2.truth.swingup-lqr.n2"]
    cells_, got = _cells(out)
    assert [(k[1], c["held"]) for k, c in cells_.items()] == [("truth", 2), ("symoden", 2)]
    row = cells_["pendulum-swingup-u2", "symoden", "swingup-lqr"]
    assert set(cells.ROW_KEYS) <= set(row) and row["model_run"].endswith("pendulum-embed.symoden.s0")
    assert row["model"] == {"store": str(results.resolve()), "run": sym.name,
                            "sha256": store.file_sha256(sym / "model.pt")}
    assert row["commit"] is None or len(row["commit"]) == 40
    not_run = {c["family"]: c for c in got["not_run"]}
    assert not_run["naive"]["why"] == "refused" and not_run["unstructured"]["why"] == "missing"
    err = capsys.readouterr().err
    assert "naive / swingup-lqr: refused" in err and "unstructured / swingup-lqr: missing" in err
    report = (out / "report" / "report.md").read_text()
    assert "| pendulum-swingup-u2 | symoden | swingup-lqr | 2/2 | 2/2 |" in report
    assert (out / "report" / "control-success.png").stat().st_size > 0
    assert main(["control-bench", "--scenarios", "nope", "--out", str(out)]) == 1
    # the store grows by records: another selection adds its cell, the others are kept as they
    # were, and the report shows the three
    stamp = {i: (out / "runs" / i / "result.json").stat().st_mtime_ns for i in ids}
    assert main(["control-bench", "--scenarios", "pendulum-swingup-u2", "--families", "naive",
                 "--controllers", "mppi-lqr", "--n", "2", "--store", str(results), "--no-video",
                 "--quiet", "--out", str(out)]) == 0
    assert {i: (out / "runs" / i / "result.json").stat().st_mtime_ns for i in ids} == stamp
    assert list(_cells(out)[0]) == [                     # in the table's order
        ("pendulum-swingup-u2", "truth", "swingup-lqr"),
        ("pendulum-swingup-u2", "naive", "mppi-lqr"),
        ("pendulum-swingup-u2", "symoden", "swingup-lqr")]
    assert "| pendulum-swingup-u2 | naive | mppi-lqr | " in (out / "report" / "report.md").read_text()


def test_a_cell_record_holds_its_episodes_and_runs_in_a_worker_as_here(tmp_path):
    from symoden_bench.closedloop import cellstore
    spec = cellstore.spec_of(SHORT, "truth", "swingup-lqr", None, 2)
    here = tmp_path / "here" / spec.id
    result = cellstore.execute(spec.to_dict(), str(here), 1)
    assert result["status"] == "finished" and store.run_problem(here) is None
    cell = cellstore.read_cell(here)
    alone = cells.run_cell(SHORT, "truth", "swingup-lqr", n=2,
                           support=cells.TrainingSupport("pendulum-embed"))
    for k in ("x", "u", "reached", "held", "returns"):
        np.testing.assert_array_equal(getattr(cell.episodes, k), getattr(alone.episodes, k))
    np.testing.assert_array_equal(cell.path["distance"], alone.path["distance"])
    t = cell.trace()
    assert t.x.shape == (21, 3) and t.err.shape == t.distance.shape == (20,)
    # the same cells through the runner's pool of two workers: the same episodes
    kw = dict(scenarios=["pendulum-swingup-u2", "pendulum-swingup"], families=["truth"],
              controllers=["swingup-lqr", "energy-shaping"], n=2, video=False, store=None)
    pooled = table.run(out=tmp_path / "pooled", workers=2, **kw)
    assert [r["scenario"] for r in pooled] == ["pendulum-swingup", "pendulum-swingup-u2"]  # in order
    u2, = (tmp_path / "pooled" / "runs").glob("pendulum-swingup-u2.*")
    full = dataclasses.replace(SHORT, name="pendulum-swingup-u2",
                               options=scenarios.SCENARIOS["pendulum-swingup-u2"].options)
    again = cells.run_cell(full, "truth", "swingup-lqr", n=2)
    np.testing.assert_array_equal(cellstore.read_cell(u2).episodes.x, again.episodes.x)
    # a cut record is named, set aside and run again; the same call again runs nothing
    (u2 / "episodes.npz").write_bytes((u2 / "episodes.npz").read_bytes()[:100])
    with pytest.raises(ValueError, match="not a readable control-benchmark cell"):
        cellstore.read_cell(u2)
    def strip(rows):
        return [{k: v for k, v in r.items() if k != "ms_per_step"} for r in rows]
    assert strip(table.run(out=tmp_path / "pooled", workers=2, **kw)) == strip(pooled)
    aside, = (tmp_path / "pooled" / "damaged").iterdir()
    assert "episodes.npz does not match its SHA-256" in (aside / "damaged.txt").read_text()
    stamp = (u2 / "result.json").stat().st_mtime_ns
    table.run(out=tmp_path / "pooled", workers=2, **kw)
    assert (u2 / "result.json").stat().st_mtime_ns == stamp


def test_the_reference_models_are_found_from_any_folder_and_their_absence_is_one_line(
        tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)                   # not the repository: found from the package
    todo, _ = table.plan(["pendulum-swingup"], ["symoden"])
    (s, fam, c, mr), = todo
    assert mr.path.parts[-3:-1] == ("paper", "runs") and mr.file.is_file()
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(cells, "committed", lambda p: tmp_path / "not-installed")
    monkeypatch.setattr(cells, "_SAID", set())
    todo, skipped = table.plan(["pendulum-swingup"], ["symoden"])
    err = capsys.readouterr().err
    assert todo == [] and skipped[0]["why"] == "missing"
    assert err.count("\n") == 1 and "are not in this installation" in err


def test_a_robustness_scenario_runs_each_familys_best_nominal_controller(tmp_path, capsys):
    # on the nominal pendulum swing-up the truth's two controllers both hold; swing-up + LQR is
    # the faster, so the pushed and shifted plants run it alone
    out, kw = tmp_path / "ctl", dict(families=["truth"], n=2, video=False, store=None)
    nominal = table.run(["pendulum-swingup-u2"], out=out, **kw)
    fastest = min(nominal, key=lambda r: r["median_time_to_target_s"])["controller"]
    assert {r["controller"] for r in nominal} == {"swingup-lqr", "mppi-lqr"}
    assert table.best_controllers(out, 2)["pendulum-swingup-u2-push", "truth", None] == fastest
    assert table.best_controllers(out, 3) == {}            # cells of another n do not count
    rows = table.run(["push", "plant-shift"], out=out, **kw)        # tags name scenarios too
    assert [(r["scenario"], r["controller"]) for r in rows if "-u2-" in r["scenario"]] == [
        ("pendulum-swingup-u2-plant80", fastest), ("pendulum-swingup-u2-plant120", fastest),
        ("pendulum-swingup-u2-push", fastest)]
    # the cartpole and acrobot have no nominal cell in this store: every controller of theirs
    assert {r["controller"] for r in rows if r["scenario"].startswith("acrobot")} == {
        "swingup-lqr", "mppi-lqr"}
    # asked in one call with its nominal scenario, a robustness scenario runs after it, with
    # the controller that did best there
    both = table.run(["pendulum-swingup-u2", "pendulum-swingup-u2-push"], out=tmp_path / "one",
                     **kw)
    assert [(r["scenario"], r["controller"]) for r in both if r["scenario"].endswith("push")] == [
        ("pendulum-swingup-u2-push", fastest)]


def test_the_best_table_names_each_controller_that_ties_and_keeps_variants_apart():
    # the README's control table: a family's best controller per scenario by held, then reached;
    # two that tie are both named (the table must not pick one at random), and a robustness
    # variant is not a nominal scenario
    from symoden_bench.closedloop import page
    counts = [("pendulum-swingup-u2", "mppi-lqr", 20, 20),
              ("pendulum-swingup-u2", "swingup-lqr", 20, 20),
              ("cartpole-swingup", "mppi-lqr", 19, 13), ("cartpole-swingup", "swingup-lqr", 20, 20),
              ("cartpole-swingup-plant120", "swingup-lqr", 3, 1)]
    cells = [{"key": (s, "symoden", c), "row": {"scenario": s, "family": "symoden",
                                                "controller": c, "reached": r, "held": h, "n": 20}}
             for s, c, r, h in counts]
    nominal = [c for c in cells if page.is_nominal(c)]
    assert len(nominal) == 4
    assert page.best_table(nominal) == (["family", "`pendulum-swingup-u2`", "`cartpole-swingup`"],
                                        [["symoden", "20/20 pump, MPPI", "20/20 pump"]])
