"""The control benchmark (symoden_bench.closedloop.cells and .table): its results.json schema,
the Wilson interval, refusals before any step, the model's error along the executed path, the report's
video grid, and the command line."""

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
    found = cells.find_models(store=None, fully_actuated=tmp_path / "fa" / "runs")
    assert list(found) == [("pendulum-embed", "symoden")]
    assert found["pendulum-embed", "symoden"].path == fa and found[
        "pendulum-embed", "symoden"].reference
    given = _fake_run(tmp_path / "given", "symoden", CHECKPOINT)
    found = cells.find_models(store=None, runs=[given], fully_actuated=tmp_path / "fa" / "runs")
    assert found["pendulum-embed", "symoden"].path == given
    assert not found["pendulum-embed", "symoden"].reference


def test_command_line_writes_results_and_report(tmp_path, capsys):
    results = tmp_path / "store"
    _fake_run(results, "symoden", CHECKPOINT)
    _fake_run(results, "naive", models.build("naive", tasks.get("pendulum-embed"), hidden=(8,)))
    _fake_run(results, "unstructured", CHECKPOINT, seed=1)      # not seed 0: not a reference
    out = tmp_path / "out"
    rc = main(["control-bench", "--scenarios", "pendulum-swingup-u2", "--families", "truth",
               "symoden,naive,unstructured", "--controllers", "swingup-lqr", "--n", "2",
               "--store", str(results), "--no-video", "--out", str(out)])
    assert rc == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert list(json.loads((out / "results.json").read_text())) == ["rows"]
    assert [(r["family"], r["held"]) for r in rows] == [("truth", 2), ("symoden", 2)]
    assert all(tuple(r) == cells.ROW_KEYS for r in rows)
    assert rows[1]["model_run"].endswith("pendulum-embed.symoden.s0")
    not_run = {c["family"]: c for c in json.loads((out / "cells.json").read_text())["not_run"]}
    assert not_run["naive"]["why"] == "refused" and not_run["unstructured"]["why"] == "missing"
    err = capsys.readouterr().err
    assert "naive / swingup-lqr: refused" in err and "unstructured / swingup-lqr: missing" in err
    report = (out / "report.md").read_text()
    assert "| pendulum-swingup-u2 | symoden | swingup-lqr | 2/2 | 2/2 |" in report
    assert (out / "success.png").stat().st_size > 0
    assert main(["control-bench", "--scenarios", "nope", "--out", str(out)]) == 1
    # a second run apart, merged into one folder: rows together, one report
    other = tmp_path / "other"
    assert main(["control-bench", "--scenarios", "pendulum-swingup-u2", "--families", "naive",
                 "--controllers", "mppi-lqr", "--n", "2", "--store", str(results), "--no-video",
                 "--out", str(other)]) == 0
    merged = table.merge([out, other], tmp_path / "merged")
    assert [(r["family"], r["controller"]) for r in merged] == [       # in the table's order
        ("truth", "swingup-lqr"), ("naive", "mppi-lqr"), ("symoden", "swingup-lqr")]
    kept = json.loads((tmp_path / "merged" / "cells.json").read_text())
    assert len(kept["cells"]) == 3 and {c["family"] for c in kept["not_run"]} == {
        "naive", "unstructured"}
    assert "| pendulum-swingup-u2 | naive | mppi-lqr | " in (
        tmp_path / "merged" / "report.md").read_text()
    # one figure of the scenario, drawn anew from the sources' traces with every cell
    report = (tmp_path / "merged" / "report.md").read_text()
    assert "(path-pendulum-swingup-u2.png)" in report and "-1.png" not in report
    assert [t.key for t in cells.load_traces(tmp_path / "merged" / cells.TRACES)] == [
        (r["scenario"], r["family"], r["controller"]) for r in merged]
    # a dropped cell leaves no row; a cell in two sources is kept once, the last one's
    kept = table.merge([out, other], tmp_path / "kept", drop=[(1, "pendulum-swingup-u2", "naive",
                                                                "mppi-lqr")])
    assert [r["family"] for r in kept] == ["truth", "symoden"]
    assert len(table.merge([out, other, other], tmp_path / "twice")) == 3
    # a folder without traces (written before they were kept): every source's figure of the
    # scenario is kept under its own name, through a second merge too
    (other / cells.TRACES).unlink()
    first = tmp_path / "first"
    table.merge([out, other], first)
    third = tmp_path / "third"
    shutil.copytree(out, third)
    table.merge([first, third], first)                  # into one of its sources
    figures = json.loads((first / "cells.json").read_text())["figures"]["pendulum-swingup-u2"]
    assert figures == ["path-pendulum-swingup-u2.png", "path-pendulum-swingup-u2-1.png",
                       "path-pendulum-swingup-u2-2.png"]
    assert all((first / f).stat().st_size > 0 for f in figures)
    assert sorted(f.name for f in first.glob("path-*.png")) == sorted(figures)


def test_a_merge_redraws_only_the_scenarios_whose_cells_changed(tmp_path, monkeypatch):
    # a video grid takes minutes at the benchmark's size: merging cells of one scenario into
    # the committed folder must leave the other scenarios' figures and videos as they are
    other = dataclasses.replace(SHORT, name="short-2")
    monkeypatch.setitem(scenarios.SCENARIOS, "short", SHORT)
    monkeypatch.setitem(scenarios.SCENARIOS, "short-2", other)
    kw = dict(families=["truth"], n=1, store=None)
    a, b, c = (tmp_path / x for x in "abc")
    table.run(["short"], controllers=["swingup-lqr"], out=a, **kw)
    table.run(["short-2"], controllers=["swingup-lqr"], out=b, **kw)
    table.run(["short"], controllers=["mppi-lqr"], out=c, **kw)
    stamp = {f: (a / f).stat().st_mtime_ns for f in ("video-short.mp4", "path-short.png")}
    table.merge([a, b], a)
    assert {f: (a / f).stat().st_mtime_ns for f in stamp} == stamp      # untouched
    videos = json.loads((a / "cells.json").read_text())["videos"]
    assert videos == {"short": ["video-short.mp4"], "short-2": ["video-short-2.mp4"]}
    assert (a / "video-short-2.mp4").stat().st_size > 0
    # a new cell of "short": its video is drawn anew, one tile per cell
    table.merge([a, c], a)
    assert (a / "video-short.mp4").stat().st_mtime_ns != stamp["video-short.mp4"]
    assert iio.imread(a / "video-short.mp4", index=None).shape[2] == 2 * bench_report.TILE[0]
    assert {r["scenario"] for r in json.loads((a / "results.json").read_text())["rows"]} == {
        "short", "short-2"}


def test_traces_round_trip_and_a_damaged_file_is_one_line(tmp_path):
    cell = cells.run_cell(SHORT, "truth", "swingup-lqr", n=2,
                          support=cells.TrainingSupport("pendulum-embed"))
    t = cell.trace()
    assert t.x.shape == (21, 3) and t.err.shape == t.distance.shape == (20,)
    path = cells.save_traces(tmp_path / cells.TRACES, [t, dataclasses.replace(
        t, family="symoden", distance=None, support_radius=None)])
    back = cells.load_traces(path)
    assert [b.family for b in back] == ["truth", "symoden"] and back[1].distance is None
    for f in ("x", "err", "distance"):
        np.testing.assert_array_equal(getattr(back[0], f), getattr(t, f))
    assert (back[0].dt, back[0].reached, back[0].support_radius) == (t.dt, t.reached,
                                                                    t.support_radius)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(cells.BenchError, match="not a file of control-benchmark traces") as e:
        cells.load_traces(path)
    assert "\n" not in str(e.value)


def test_cells_run_in_worker_processes_as_they_do_here(tmp_path):
    kw = dict(scenarios=["pendulum-swingup-u2", "pendulum-swingup"], families=["truth"],
              controllers=["swingup-lqr", "energy-shaping"], n=2, video=False, store=None)
    here = table.run(out=tmp_path / "here", **kw)
    pooled = table.run(out=tmp_path / "pooled", workers=2, **kw)

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "ms_per_step"} for r in rows]
    assert len(here) == 2 and strip(pooled) == strip(here)
    for a, b in zip(*(cells.load_traces(tmp_path / d / cells.TRACES) for d in ("here", "pooled"))):
        np.testing.assert_array_equal(a.x, b.x)


def test_an_interrupted_benchmark_resumes_from_the_cells_it_finished(tmp_path, monkeypatch,
                                                                    capsys):
    kw = dict(scenarios=["pendulum-swingup-u2", "pendulum-swingup"], families=["truth"],
              controllers=["swingup-lqr", "energy-shaping"], n=2, video=False, store=None)
    whole = table.run(out=tmp_path / "whole", **kw)
    run_cell, calls = table.run_cell, []

    def interrupted(*a, **k):
        calls.append(a[:3])
        if len(calls) == 2:
            raise KeyboardInterrupt                     # Ctrl-C during the second cell
        return run_cell(*a, **k)
    monkeypatch.setattr(table, "run_cell", interrupted)
    with pytest.raises(KeyboardInterrupt):
        table.run(out=tmp_path / "cut", **kw)
    assert len(list((tmp_path / "cut" / table.PARTIAL).glob("*.npz"))) == 1
    assert not (tmp_path / "cut" / "results.json").exists()
    calls.clear()
    resumed = table.run(out=tmp_path / "cut", **kw)     # the same call again
    assert len(calls) == 1                              # only the cell not finished ran

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "ms_per_step"} for r in rows]
    assert strip(resumed) == strip(whole)
    for a, b in zip(*(cells.load_traces(tmp_path / d / cells.TRACES) for d in ("whole", "cut"))):
        np.testing.assert_array_equal(a.x, b.x)
    assert not (tmp_path / "cut" / table.PARTIAL).exists()
    # a damaged finished cell is run again, not trusted
    monkeypatch.setattr(table, "run_cell", run_cell)
    (tmp_path / "cut" / table.PARTIAL).mkdir()
    job = (scenarios.SCENARIOS["pendulum-swingup"], "truth", "energy-shaping", None, 2, None)
    (tmp_path / "cut" / table.PARTIAL / f"{table._digest(job)}.npz").write_bytes(b"not a zip")
    capsys.readouterr()
    assert strip(table.run(out=tmp_path / "cut", **kw)) == strip(whole)
    warned = [line for line in capsys.readouterr().err.splitlines() if "damaged" in line]
    assert len(warned) == 1 and "set aside as" in warned[0] and "run again" in warned[0]
    aside = tmp_path / "cut" / table.PARTIAL / f"{table._digest(job)}.damaged"
    assert aside.read_bytes() == b"not a zip"                # kept for a look, not trusted


def test_the_reference_models_are_found_from_any_folder_and_their_absence_is_one_line(
        tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)                   # not the repository: found from the package
    todo, _ = table.plan(["pendulum-swingup"], ["symoden"])
    (s, fam, c, mr), = todo
    assert mr.path.parts[-3:-1] == ("paper", "runs") and mr.file.is_file()
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(cells, "committed", lambda p: tmp_path / "not-installed")
    todo, skipped = table.plan(["pendulum-swingup"], ["symoden"])
    err = capsys.readouterr().err
    assert todo == [] and skipped[0]["why"] == "missing"
    assert err.count("\n") == 1 and "are not in this installation" in err
