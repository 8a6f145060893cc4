"""The second hostile-user pass: each fault it found, reproduced here, and held after its fix.
Data loss (a user's folder emptied or replaced, one store's entry or record overwritten), reads
outside a store, an archive whose headers lie, and inputs that gave tracebacks or were silently
accepted; each now refused in one line with nothing lost."""

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from symoden_bench import models, report, runner, score, store, sweep
from symoden_bench.closedloop import table
from symoden_bench.train import TrainConfig, claim_run_folder, load_run, train

ONE_RUN = ['sweep.tasks=["pendulum-qp"]', 'sweep.models=["naive"]', "train.epochs=2"]


def _digest(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _cli(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "symoden_bench", *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def one_run_store(tmp_path_factory):
    """A store of one finished (tiny) run, to be copied by each test that changes it."""
    out = tmp_path_factory.mktemp("store") / "store"
    s = runner.run_sweep(sweep.load("smoke", ONE_RUN), out, workers=1, threads=1,
                         progress=False)
    assert s.complete and len(s.finished) == 1
    return out


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / src.name
    shutil.copytree(src, dst, symlinks=True)
    return dst


# --- 1. train --out never empties a folder symoden-bench did not write -------------------------

def test_train_out_refuses_a_folder_of_the_users_own_files(tmp_path):
    videos = tmp_path / "Videos"
    videos.mkdir()
    for name in ("holiday.mp4", "talk.mp4"):
        (videos / name).write_bytes(os.urandom(256))
    before = _digest(videos)
    c = TrainConfig(task="pendulum-qp", model="naive", epochs=1, n_train=4).resolved()
    for force in (False, True):
        with pytest.raises(ValueError, match="is not a run folder .symoden-bench did not write"):
            claim_run_folder(videos, c, resume=False, force=force)
    r = _cli("train", "--task", "pendulum-qp", "--model", "naive", "--epochs", "1", "--out",
             videos, "--force")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert _digest(videos) == before


def test_a_committed_run_folder_without_the_marker_is_still_a_run_folder(tmp_path):
    """Run folders written before the marker (config.json with status.json) are recognised."""
    committed = (Path(__file__).resolve().parents[1] / "docs" / "results" / "archive"
                 / "paper-t2-naive-s0")
    d = _copy(committed, tmp_path)
    assert store.is_run_folder(d) and not (d / store.MARKER).exists()
    c = TrainConfig(task="pendulum-qp", model="naive", epochs=1, n_train=4).resolved()
    with pytest.raises(ValueError, match="holds a run of another config"):
        claim_run_folder(d, c, resume=False, force=False)
    claim_run_folder(d, c, resume=False, force=True)           # replaced only when forced
    assert not (d / "model.pt").exists()


# --- 2-4, 13. the control benchmark's folder ----------------------------------------------------

def _bench_args(out):
    return dict(scenarios=["pendulum-swingup-u2"], families=["truth"],
                controllers=["swingup-lqr"], out=out, n=1, video=False)


def test_control_bench_refuses_a_folder_that_is_not_a_results_store(tmp_path, capsys):
    # e.g. a benchmark folder of the format before cells were records (results.json, cells.json)
    out = tmp_path / "control"
    out.mkdir()
    rows = [{"scenario": "acrobot-swingup", "family": "symoden", "controller": "swingup-lqr"}]
    (out / "results.json").write_text(json.dumps({"rows": rows}))
    before = _digest(out)
    with pytest.raises(table.BenchError, match="exists and is not a symoden-bench results "
                                               "folder .no store.json.; choose an empty or new"):
        table.run(**_bench_args(out))
    assert _digest(out) == before
    from symoden_bench.cli import main
    assert main(["control-bench", "--scenarios", "pendulum-swingup-u2", "--families", "truth",
                 "--controllers", "swingup-lqr", "--n", "1", "--out", str(out)]) == 1
    assert capsys.readouterr().err.count("\n") == 1 and _digest(out) == before


def test_two_control_benchmarks_on_one_folder_the_second_is_refused(tmp_path):
    out = tmp_path / "control"
    with runner.lock(out, "control benchmark"):
        with pytest.raises(store.StoreError, match="another control benchmark is running"):
            table.run(**_bench_args(out))
    assert not list((out / "runs").iterdir())


def test_a_benchmark_whose_every_cell_is_refused_says_why(tmp_path):
    with pytest.raises(table.BenchError, match="nothing to run, every cell is refused or has no "
                                               "model: .*needs energy, which the naive family"):
        table.run(**{**_bench_args(tmp_path / "control"), "families": ["naive"]})
    assert not (tmp_path / "control").exists()


# --- 5. score --name: one entry per data seed, replaced only when asked -------------------------

def test_an_external_entry_is_never_replaced_silently(one_run_store, tmp_path):
    out = _copy(one_run_store, tmp_path)
    m = {"train": {"mean": 1.0}}
    kw = dict(name="mine", task="pendulum-qp", n_train=64, source="x.npz")
    a = store.add_external(out, data_seed=0, metrics=m, **kw)
    b = store.add_external(out, data_seed=1, metrics=m, **kw)     # another seed: its own entry
    assert a != b and a.exists() and b.exists()
    with pytest.raises(store.StoreError, match="already holds 'mine' on pendulum-qp .*--replace"):
        store.add_external(out, data_seed=0, metrics={"train": {"mean": 2.0}}, **kw)
    assert json.loads((a / "metrics.json").read_text()) == m
    store.add_external(out, data_seed=0, metrics={"train": {"mean": 2.0}}, replace=True, **kw)
    assert json.loads((a / "metrics.json").read_text()) == {"train": {"mean": 2.0}}


# --- 6. evaluate never changes a store's record --------------------------------------------------

def test_evaluate_writes_beside_a_stores_record(one_run_store, tmp_path):
    out = _copy(one_run_store, tmp_path)
    run = next((out / "runs").iterdir())
    record = (run / "metrics.json").read_bytes()
    r = _cli("evaluate", run, "--solver", "euler")
    assert r.returncode == 0, r.stderr
    assert (run / "metrics.json").read_bytes() == record
    beside = json.loads((run / "metrics-euler.json").read_text())
    assert beside["train"] != json.loads(record)["train"]          # Euler's own numbers
    assert store.run_problem(run) is None                           # the run is still sound


# --- 7. report --out writes only into a report's folder -----------------------------------------

def test_report_out_refuses_a_folder_it_did_not_write(one_run_store, tmp_path):
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "report.md").write_text("chapter 4")
    (mine / "results.csv").write_text("my data")
    with pytest.raises(ValueError, match="not a report of symoden-bench.*--force"):
        report.write(one_run_store, mine)
    assert (mine / "report.md").read_text() == "chapter 4"
    again = report.write(one_run_store, tmp_path / "fresh")
    report.write(one_run_store, again)                             # its own folder: rewritten
    report.write(one_run_store, mine, force=True)
    assert (mine / "report.md").read_text() != "chapter 4"


# --- 8. nothing outside the store is read into a report -----------------------------------------

def test_a_link_out_of_the_store_is_neither_embedded_nor_trusted(one_run_store, tmp_path):
    out = _copy(one_run_store, tmp_path)
    run = next((out / "runs").iterdir())
    secret = tmp_path / "secret.txt"
    secret.write_text("password=hunter2")
    (run / "control-pendulum.json").write_text(json.dumps({"success": True}))
    (run / "pendulum.mp4").symlink_to(secret)
    written = report.write(out, tmp_path / "report")
    page = (written / "report.html").read_text()
    import base64
    assert base64.b64encode(secret.read_bytes()).decode()[:16] not in page
    assert "hunter2" not in page
    rec = store.read_run(run)
    assert rec.status == "damaged" and "symbolic link" in rec.reason
    assert not list(written.glob(".report*")) and not list(written.glob(".results*"))


# --- 9, 11. predictions files: headers first, real floats only ---------------------------------

def _npz_declaring(path: Path, shapes: dict, dtype="<f8") -> Path:
    from numpy.lib import format as npy
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, shape in shapes.items():
            buf = io.BytesIO()
            npy.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False,
                                             "shape": shape})
            z.writestr(f"{name}.npy", buf.getvalue() + bytes(1024))
    return path


def test_a_predictions_file_that_declares_a_huge_array_is_refused_from_its_header(tmp_path):
    bomb = _npz_declaring(tmp_path / "bomb.npz", {"train": (10 ** 8,), "test": (10 ** 8,),
                                                  "prediction": (10 ** 8,)})
    assert bomb.stat().st_size < 10_000
    import resource
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ValueError, match=r"train split must have shape \(80, 20, 3\), got "
                                         r"\(100000000,\)"):
        score.score_predictions(bomb, "pendulum-embed", n_train=16)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000   # KiB


@pytest.mark.parametrize("dtype", [np.complex128, np.bool_, np.str_, np.int64])
def test_predictions_must_be_real_floating_point(dtype, tmp_path):
    from symoden_bench import data
    ds = data.load("pendulum-embed", n_train=16)
    preds = {k: s.x.astype(dtype) for k, s in ds.splits().items()}
    with pytest.raises(ValueError, match="must be real floating point, got dtype"):
        score.score_predictions(preds, "pendulum-embed", n_train=16)
    np.savez(tmp_path / "p.npz", **preds)
    with pytest.raises(ValueError, match="must be real floating point, got dtype"):
        score.score_predictions(tmp_path / "p.npz", "pendulum-embed", n_train=16)


# --- 10. MUJOCO_GL spelled by hand ---------------------------------------------------------------

@pytest.mark.parametrize("value", ["EGL", "Egl", " egl", "glx"])
def test_a_hand_written_mujoco_gl_breaks_no_command_that_renders_nothing(value):
    env = {**os.environ, "MUJOCO_GL": value}
    r = subprocess.run([sys.executable, "-c", "import symoden_bench.envs, os; "
                        "print(os.environ['MUJOCO_GL'])"], capture_output=True, text=True,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-1000:]
    warnings = [x for x in r.stderr.splitlines() if x.startswith("warning")]
    if value == "glx":          # MuJoCo's, not dm_control's: GL off, said once
        assert r.stdout.strip() == "disable" and len(warnings) == 1 and "MUJOCO_GL=glx is" in \
            warnings[0]
    else:
        assert r.stdout.strip() == "egl" and not warnings


# --- 12. a store.json of the wrong shape ---------------------------------------------------------

@pytest.mark.parametrize("body, needle", [
    ("[]", "must be a JSON object"),
    ('{"format": 1}', "key 'sweeps' must be a list"),
    ('{"format": 1, "sweeps": [{}]}', r"sweeps\[0\]: key 'preset' must be a str"),
    ('{"format": 1, "sweeps": [{"preset": "p", "spec": {}, "runs": [1]}]}', "must list run ids"),
])
def test_a_store_json_of_the_wrong_shape_is_one_line(body, needle, one_run_store, tmp_path):
    out = _copy(one_run_store, tmp_path)
    (out / "store.json").write_text(body)
    with pytest.raises(store.StoreError, match=needle):
        store.open_store(out)
    r = _cli("report", out)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr


# --- 14. a model file of another task ------------------------------------------------------------

def test_a_model_of_another_task_in_a_run_folder_is_named(tmp_path):
    arch = {"hidden": [8, 8]}
    for task in ("cartpole", "acrobot"):
        train(TrainConfig(task=task, model="naive", epochs=1, n_train=4, arch=arch),
              tmp_path / task, progress=False)
    shutil.copy(tmp_path / "acrobot" / "model.pt", tmp_path / "cartpole" / "model.pt")
    with pytest.raises(ValueError, match="is a model of acrobot .* but the run is of cartpole"):
        load_run(tmp_path / "cartpole")
    r = _cli("render", "--task", "cartpole", "--run", tmp_path / "cartpole", "--out",
             tmp_path / "v.mp4")
    assert r.returncode == 1 and "is a model of acrobot" in r.stderr, r.stderr


# --- 15. the Python API takes task names; no zero width -----------------------------------------

def test_models_take_a_task_name_and_refuse_a_zero_width():
    assert models.build("symoden", "cartpole").geometry.obs_dim == 5
    assert models.supports("lnn", "acrobot") and not models.supports("lnn", "pendulum-qp")
    with pytest.raises(ValueError, match=r"hidden widths must be integers >= 1, got \[0\]"):
        models.build("naive", "cartpole", hidden=[0])


# --- 16. a gymnasium step after the episode's end ------------------------------------------------

def test_a_gymnasium_step_after_the_end_needs_a_reset():
    gymnasium = pytest.importorskip("gymnasium")
    import symoden_bench.envs  # noqa: F401  (registers the ids)
    env = gymnasium.make("symoden_bench/pendulum-swingup-v0", time_limit=0.2)
    env.reset(seed=0)
    for _ in range(100):
        *_, terminated, truncated, _ = env.step(np.zeros(1))
        if terminated or truncated:
            break
    assert truncated
    with pytest.raises(gymnasium.error.ResetNeeded, match="call reset"):
        env.step(np.zeros(1))
    env.reset(seed=1)
    env.step(np.zeros(1))


# --- 17. a preset is checked once per model, and a huge grid refused before any work -------------

def test_a_preset_builds_each_model_once_on_the_meta_device(monkeypatch):
    from symoden_bench import runspec
    runspec._check_model.cache_clear()
    built = []
    real = models.build

    def counting(name, task, **arch):
        model = real(name, task, **arch)
        built.append((name, getattr(task, "name", task), next(model.parameters()).device.type))
        return model
    monkeypatch.setattr(models, "build", counting)
    preset = sweep.load("sizes")                  # 105 runs of 15 (family, task) pairs
    pairs = {(s.config.model, s.config.task) for s in preset.runs()}
    assert len(preset.runs()) == 105 and len(built) == len(pairs) == 15
    assert {device for *_, device in built} == {"meta"}


def test_a_grid_of_a_million_runs_is_refused_before_it_is_expanded(monkeypatch):
    monkeypatch.setattr(sweep.Preset, "runs", lambda self: pytest.fail("expanded"))
    seeds = "sweep.seeds=[" + ",".join(map(str, range(10 ** 6))) + "]"
    with pytest.raises(sweep.PresetError, match="grid of 3,000,000 runs, more than 10,000; "
                                                "pass --force"):
        sweep.load("smoke", ['sweep.models=["naive"]', seeds])


# --- 18. mixed precision where the CPU has no bfloat16 path --------------------------------------

def test_bfloat16_without_hardware_warns_and_a_preset_falls_back(monkeypatch, capsys):
    from symoden_bench import train as train_module
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    why = train_module.slow_bfloat16("cpu")
    assert "AVX2" in why and "12x slower" in why
    assert train_module.slow_bfloat16("cuda") is None
    preset = sweep.load("smoke", [*ONE_RUN, 'train.dtype="bfloat16"'])
    assert preset.train["dtype"] == "float32"
    assert all(s.config.dtype == "float32" for s in preset.runs())
    err = capsys.readouterr().err
    assert err.count("falls back to float32") == 1


# --- 15. every public function takes a task's name, and checks its arrays' shapes ---------------

def _task_calls():
    """A call with a task's name (and small sizes) for every public function that takes a task."""
    from symoden_bench import data
    tpl = score.template("pendulum-embed", n_train=4)
    preds = {k: np.repeat(tpl[k]["x0"][:, None], tpl[k]["shape"][1], axis=1)
             for k in ("train", "test", "prediction")}
    return {
        ("tasks", "variant"): lambda: __import__("symoden_bench.tasks").tasks.variant(
            "cartpole", "noise1pct"),
        ("models", "supports"): lambda: models.supports("symoden", "cartpole"),
        ("models", "build"): lambda: models.build("symoden", "cartpole"),
        ("models", "check"): lambda: models.check("lnn", "acrobot"),
        ("data", "generate"): lambda: data.generate("pendulum-embed", n_train=4),
        ("data", "load"): lambda: data.load("pendulum-embed", n_train=4),
        ("data", "cache_key"): lambda: data.cache_key("pendulum-embed", 4, 0),
        ("data", "cache_path"): lambda: data.cache_path("pendulum-embed", 4, 0),
        ("data", "observation_noise"): lambda: data.observation_noise(
            "pendulum-embed", data.load("pendulum-embed", n_train=4).train, 0.01,
            np.random.default_rng(0)),
        ("score", "template"): lambda: score.template("pendulum-embed", n_train=4),
        ("score", "score_predictions"): lambda: score.score_predictions(preds, "pendulum-embed",
                                                                        n_train=4),
        ("score", "score_model"): lambda: score.score_model(
            lambda x, u: torch.zeros_like(x), "pendulum-embed", n_train=4),
    }


def test_every_public_function_that_takes_a_task_takes_its_name():
    import inspect

    from symoden_bench import data, systems, tasks
    calls = _task_calls()
    taking = {(m.__name__.rsplit(".", 1)[1], n) for m in (systems, tasks, models, data, score)
              for n in m.__all__
              if callable(getattr(m, n)) and not inspect.isclass(getattr(m, n))
              and "task" in inspect.signature(getattr(m, n)).parameters}
    assert taking == set(calls)                  # a new function joins this list
    for key, call in calls.items():
        call()                                   # no AttributeError from a str


@pytest.mark.parametrize("name", ["pendulum", "cartpole", "acrobot", "cartpole-fa", "acrobot-fa"])
def test_every_analytic_method_names_the_shape_it_needs(name):
    from symoden_bench import systems
    from symoden_bench.systems.base import _CHECKED, _WIDTHS
    s = systems.load(name)
    for method, args in _CHECKED.items():
        widths = {a: getattr(s, _WIDTHS[a]) for a in args}
        good = [np.zeros((3, widths[a])) for a in args]
        getattr(s, method)(*good)
        for k, a in enumerate(args):
            bad = list(good)
            bad[k] = np.zeros((3, widths[a] + 1))
            with pytest.raises(ValueError, match=rf"{method}: {a} must have shape \(\.\.\., "
                                                 rf"{widths[a]}\), got \(3, {widths[a] + 1}\)"):
                getattr(s, method)(*bad)


def test_a_tasks_observation_of_the_wrong_width_is_named():
    from symoden_bench import tasks
    t = tasks.get("cartpole")
    with pytest.raises(ValueError, match=r"cartpole: x must have shape \(\.\.\., 5\) \(x, cos "):
        t.energy(np.zeros((4, 6)))
