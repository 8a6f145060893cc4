"""The benchmark runner: presets checked before any work, the smoke preset end to end through
both backends (a real local Ray) with identical stores, a sweep killed midway resumed with no run
lost or run twice, failures recorded and reported, incompatible stores refused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from symoden_bench import report, runner, store, sweep
from symoden_bench.store import StoreError, open_store
from symoden_bench.train import TrainConfig, load_run

SMALL = ["sweep.tasks=[\"pendulum-qp\", \"pendulum-embed\"]"]


def _results(store: Path) -> dict:
    return {d.name: json.loads((d / "result.json").read_text())
            for d in (store / "runs").iterdir() if (d / "result.json").exists()}


def test_presets_load_and_expand():
    for name in sweep.names():
        assert sweep.load(name).runs()
    paper = sweep.load("paper").runs()
    # tasks 1-4 x the paper's families (no geometric on task 1) x 3 seeds = 15 x 3, and ours:
    # dissipative on tasks 1-4, LNN and DeLaN on tasks 2-4 (10 x 3)
    assert len(paper) == 75
    assert all(r.config.epochs == 1000 and r.config.n_train == 64 and r.config.tau == 3
               for r in paper)
    assert len({r.id for r in paper}) == 75
    stress = sweep.load("stress").runs()
    # 20 task variants; per condition and seed: 5 families on task 1, 7 on each of tasks 2-4
    assert len(stress) == 390 and len({r.id for r in stress}) == 390
    assert {r.config.updates for r in stress} == {500}      # HNN too, at one batch an epoch
    tau = sweep.load("tau").runs()
    assert [r.config.tau for r in tau] == [1, 2, 3, 4, 5]
    # appendix C: 25 trajectories of 45 points, tau = 1 (the finite difference's counterpart);
    # 2 tasks x 2 families x seeds 0-2
    ablation = sweep.load("hnn").runs()
    assert len(ablation) == 12 and {r.config.seed for r in ablation} == {0, 1, 2}
    assert all(r.config.n_train == 25 and r.config.tau == 1 for r in ablation)
    # HNN fits derivatives: no horizon, so one run however many taus the sweep lists
    hnn = sweep.load("smoke", ["sweep.tau=[1, 2, 3]", "sweep.models=[\"hnn\"]"]).runs()
    assert len(hnn) == 1


def test_a_budget_in_updates_gives_every_family_the_same_number_of_updates():
    """``train.updates``: epochs = updates / the run's updates an epoch (5 control groups on
    task 1, one derivative batch for HNN); a budget that is not whole epochs, or one set twice,
    is refused in one line."""
    few = sweep.load("stress", ["train.updates=50", 'sweep.tasks=["pendulum-qp"]']).runs()
    assert {r.config.model: r.config.epochs for r in few} == {
        "naive": 10, "unstructured": 10, "symoden": 10, "dissipative": 10, "hnn": 50}
    with pytest.raises(sweep.PresetError, match=r"stress\.toml: train\.updates = 7 is not a whole "
                       r"number of epochs of \w+ on pendulum-qp \(5 updates an epoch\)"):
        sweep.load("stress", ["train.updates=7"])
    with pytest.raises(sweep.PresetError, match="sets both epochs and updates"):
        sweep.load("smoke", ["train.updates=10"])


def test_overrides_change_the_run_ids():
    a = sweep.load("smoke").runs()[0]
    b = sweep.load("smoke", ["train.epochs=3"]).runs()[0]
    assert a.config.epochs == 2 and b.config.epochs == 3 and a.id != b.id


def test_overrides_as_data_are_the_overrides_as_text():
    """``run --tasks/--models/--seeds/--device`` pass values, not TOML text: the same runs, and
    a value is checked as the preset's own would be."""
    text = sweep.load("smoke", ['sweep.tasks=["cartpole"]', "sweep.seeds=[3, 4]",
                                'train.device="cpu"'])
    data = sweep.load("smoke", values={"sweep.tasks": ["cartpole"], "sweep.seeds": [3, 4],
                                       "train.device": "cpu"})
    assert [s.id for s in data.runs()] == [s.id for s in text.runs()] and len(data.runs()) == 14
    with pytest.raises(sweep.PresetError, match="unknown task 'cart pole'"):
        sweep.load("smoke", values={"sweep.tasks": ["cart pole"]})


@pytest.mark.parametrize("body, needle", [
    ("[sweep]\ntasks='all'\nmodels='all'\nseeds=[0]\nn_train=[4]\ntau=[3]\n[train]\nepoch=3\n",
     "unknown key train.epoch"),
    ("[sweep]\ntasks='all'\nmodels='all'\nseeds=[0]\nn_train=[4]\ntau=[3]\n[train]\nepochs='3'\n",
     "key 'train.epochs' must be int"),
    ("[sweep]\ntasks=['pendulum']\nmodels='all'\nseeds=[0]\nn_train=[4]\ntau=[3]\n",
     "unknown task 'pendulum'"),
    ("[sweep]\ntasks='all'\nmodels=['symoden', 'lstm']\nseeds=[0]\nn_train=[4]\ntau=[3]\n",
     "unknown model family 'lstm'"),
    ("[sweep]\ntasks='all'\nmodels='all'\nseeds=[0]\nn_train=[4]\n", "missing key sweep.tau"),
    ("[sweep]\ntasks='all'\nmodels='all'\nseeds=[-1]\nn_train=[4]\ntau=[3]\n", "sweep.seeds"),
    ("[sweep]\ntasks='all'\nmodels='all'\nseeds=[0]\nn_train=[4]\ntau=[30]\n", "tau = 30"),
    ("[sweeps]\n", "unknown section(s) sweeps"),
    ("[sweep]\ntasks='all'\nmodels='all'\nseeds=[0]\nn_train=[4]\ntau=[3]\n[control]\nvideos=1\n",
     "unknown key control.videos"),
    ("[sweep\n", "not valid TOML"),
])
def test_bad_presets_name_the_file_and_key(tmp_path, body, needle):
    path = tmp_path / "mine.toml"
    path.write_text(body)
    with pytest.raises(sweep.PresetError) as e:
        sweep.load(str(path))
    assert needle in str(e.value) and str(path) in str(e.value)


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(sweep.PresetError, match="quick"):
        sweep.load("quik")


def test_smoke_preset_through_both_backends_gives_the_same_store(tmp_path):
    pytest.importorskip("ray")
    preset = sweep.load("smoke", SMALL)
    stores = {}
    for backend in ("local", "ray"):
        out = tmp_path / backend
        s = runner.run_sweep(preset, out, backend=backend, workers=2, threads=1, progress=False)
        assert s.complete and len(s.finished) == s.total == len(preset.runs())
        stores[backend] = out
    ids = sorted(_results(stores["local"]))
    assert ids == sorted(_results(stores["ray"])) and len(ids) == len(preset.runs())
    for run_id in ids:
        a, b = (json.loads((stores[k] / "runs" / run_id / "metrics.json").read_text())
                for k in ("local", "ray"))
        for split in ("train", "test", "prediction"):     # same seeds, same threads: same numbers
            assert a[split]["mean"] == b[split]["mean"], (run_id, split)
        prov = json.loads((stores["ray"] / "runs" / run_id / "provenance.json").read_text())
        assert prov["machine"]["torch_threads"] == 1
        assert prov["dependencies"]["torch"] and prov["code"]["symoden_bench"]
        cfg = json.loads((stores["ray"] / "runs" / run_id / "config.json").read_text())
        assert cfg["dataset"]["sha256"] and cfg["dataset"]["dataset"].endswith("-v1")


def test_a_killed_sweep_resumes_without_losing_or_repeating_runs(tmp_path):
    out = tmp_path / "store"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "symoden_bench", "run", "smoke", "--out", str(out),
           "--workers", "1", "--threads", "1", "--no-report", "--quiet", "--set", SMALL[0]]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    total = len(sweep.load("smoke", SMALL).runs())
    deadline = time.time() + 240
    try:
        while time.time() < deadline and len(_results(out) if (out / "runs").exists() else {}) < 2:
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)             # the whole sweep, workers included
        proc.wait()
    before = _results(out)
    assert 2 <= len(before) < total, "the sweep should have been stopped midway"
    summary = runner.run_sweep(sweep.load("smoke", SMALL), out, workers=1, threads=1,
                               progress=False)
    after = _results(out)
    assert set(after) == {s.id for s in sweep.load("smoke", SMALL).runs()}   # none lost
    assert set(summary.skipped) == set(before)                                # none rerun
    assert all(after[k]["started"] == before[k]["started"] for k in before)
    assert all(r["status"] == "finished" for r in after.values())
    records = report.collect(out)
    assert len(records) == total and {r["status"] for r in records} == {"finished"}


def test_a_failed_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    good = sweep.load("smoke", SMALL + ["sweep.models=[\"naive\"]"])
    good.arch = {"naive": {"hidden": [8]}, "symoden": {"L": [8], "V": [8], "g": [8],
                                                        "bogus": [1]}}
    good.models = ["naive", "symoden"]                 # symoden's arch fails inside the run
    s = runner.run_sweep(good, tmp_path / "s", workers=1, threads=1, progress=False)
    assert len(s.failed) == 2 and len(s.finished) == 2
    run_dir = tmp_path / "s" / "runs" / s.failed[0]
    assert "bogus" in (run_dir / "traceback.txt").read_text()
    assert json.loads((run_dir / "result.json").read_text())["status"] == "failed"
    path = report.write(tmp_path / "s")
    text = (path / "report.md").read_text()
    runs_table = text.split("## Runs")[1]
    assert runs_table.count("| failed |") == 2 and "bogus" in runs_table


def test_a_store_of_another_format_is_refused(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "store.json").write_text(json.dumps({"format": 99, "version": "9"}))
    with pytest.raises(StoreError, match=r"store\.json: key 'format' is 99"):
        runner.run_sweep(sweep.load("smoke"), tmp_path / "old", progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a symoden-bench results folder"):
        open_store(tmp_path / "other")
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_run_spec_round_trips():
    spec = sweep.RunSpec(TrainConfig(task="cartpole", model="geometric", epochs=7))
    again = sweep.RunSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again.id == spec.id and again.config == spec.config


def test_one_sweep_at_a_time_per_store(tmp_path):
    out = open_store(tmp_path / "s")
    with runner.lock(out):
        with pytest.raises(StoreError, match="another sweep is running"):
            runner.run_sweep(sweep.load("smoke", SMALL), out, progress=False)
    s = runner.run_sweep(sweep.load("smoke", SMALL + ['sweep.models=["naive"]']), out,
                         workers=1, threads=1, progress=False)
    assert s.complete and len(s.finished) == 2


def test_a_control_section_scores_each_learned_model_as_a_cell_of_the_store(tmp_path):
    """[control] scenarios: after training, each run of a family with an energy and g on a
    scenario's task (here the paper's pendulum swing-up) is a control-benchmark cell of the
    store under the scenario's default law; a family without V (naive) is refused, a task
    without a scenario (pendulum-qp) has none; the report shows the cell, its figure and video
    grid; a second call redoes nothing."""
    import imageio.v3 as iio

    from symoden_bench.closedloop import cells, cellstore
    preset = sweep.load("smoke", ['sweep.tasks=["pendulum-qp", "pendulum-embed"]',
                                  'sweep.models=["symoden", "naive"]',
                                  'control.scenarios=["paper"]', "control.n=3"])
    assert preset.control == ("pendulum-swingup", "cartpole-fa-upright", "acrobot-fa-upright")
    out = tmp_path / "store"
    s = runner.run_sweep(preset, out, workers=2, threads=1, progress=False)
    assert s.complete and len(s.finished) == 4
    sym = next((out / "runs").glob("pendulum-embed.symoden.*"))
    cell, = s.controlled
    assert cell.startswith("pendulum-swingup.symoden.energy-shaping.n3.")
    got = cellstore.read_cell(out / "runs" / cell)
    alone = cells.run_cell("pendulum-swingup", "symoden", "energy-shaping",
                           load_run(sym).model, n=3)
    np.testing.assert_array_equal(got.episodes.x, alone.episodes.x)   # its own default law
    assert store.check(out, preset).complete          # cells are records, not extra runs
    stamp = (out / "runs" / cell / "result.json").stat().st_mtime_ns
    again = runner.run_sweep(preset, out, workers=2, threads=1, progress=False)
    assert again.controlled == [cell] and len(again.skipped) == again.total
    assert (out / "runs" / cell / "result.json").stat().st_mtime_ns == stamp     # kept
    md = (report.write(out) / "report.md").read_text()
    assert "| pendulum-swingup | symoden | energy-shaping | " in md
    assert "naive / energy-shaping: refused: energy-shaping needs" in md
    frames = iio.imread(out / "report" / "video-pendulum-swingup.mp4", index=None)
    assert len(frames) == 201                            # 200 steps of 0.05 s, one tile


def test_a_runs_peak_memory_is_its_own_not_the_workers():
    # a pool worker runs many runs: the peak it reports after each must not carry an earlier
    # run's. In a fresh process, as a worker is (pytest's own has grown by then): touch 400 MiB,
    # free it, reset; the peak read afterwards is far below it
    script = """
import numpy as np
from symoden_bench import runner
big = np.ones(400 * 2**20 // 8)
before = runner._peak_MiB()
del big
scope = runner._reset_peak()
small = np.ones(2**20)
print(before, scope, runner._peak_MiB())
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True).stdout.split()
    before, scope, after = float(out[0]), out[1], float(out[2])
    assert before > 400 and scope == "run"
    assert after < before - 300, (before, after)


def test_a_store_of_another_preset_or_a_renamed_run_is_refused_before_any_run(tmp_path):
    out = open_store(tmp_path / "s")
    info = json.loads((out / "store.json").read_text())
    info["sweeps"].append({"preset": "tau", "runs": []})
    (out / "store.json").write_text(json.dumps(info))
    with pytest.raises(StoreError, match=r"holds runs of preset 'tau', not 'smoke'"):
        runner.run_sweep(sweep.load("smoke"), out, progress=False)
    assert not list((out / "runs").iterdir())
    info["sweeps"] = []
    (out / "store.json").write_text(json.dumps(info))
    spec = sweep.load("smoke").runs()[0]
    d = out / "runs" / (spec.id[:-8] + "00000000")         # the folder of another hash
    d.mkdir()
    (d / "spec.json").write_text(json.dumps(spec.to_dict()))
    with pytest.raises(StoreError, match="not the folder's name"):
        runner.run_sweep(sweep.load("smoke"), out, progress=False)
    assert [p.name for p in (out / "runs").iterdir()] == [d.name]
