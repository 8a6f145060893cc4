"""Reliability: a sweep stopped by Ctrl-C or by the death of its process, names that would become
paths outside their folder, damaged files of a store, runs of two configs in one folder,
simulations and scores that would return nonsense, and bad options: each stopped or refused with
one line that names what is wrong, nothing lost and nothing trusted half-written."""

import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from symoden_bench import runner, store, sweep
from symoden_bench.store import StoreError, file_sha256, run_problem
from symoden_bench.train import load_run

ONE_RUN = ['sweep.tasks=["pendulum-qp"]', 'sweep.models=["naive"]']


def _workers(pid: int) -> list[int]:
    """The pool workers among the children of ``pid`` (not multiprocessing's resource tracker,
    which writes nothing and leaves when its pipe closes)."""
    try:
        children = [int(k) for k in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []
    return [k for k in children if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]


def _default_sigint() -> None:
    """In a child before exec: SIGINT as a shell gives it (default and unblocked), whatever this
    test process inherited or was left with by an earlier test's libraries."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _long_sweep(out: Path):
    """A sweep of one long run (naive on task 1, 10^6 epochs), started in its own process group,
    returned once its worker has written a checkpoint."""
    cmd = [sys.executable, "-m", "symoden_bench", "run", "smoke", "--out", str(out),
           "--workers", "1", "--threads", "1", "--no-report", "--quiet",
           "--set", "train.epochs=1000000", *(a for o in ONE_RUN for a in ("--set", o))]
    proc = subprocess.Popen(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"},
                            start_new_session=True, preexec_fn=_default_sigint,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not list(out.glob("runs/*/checkpoint.pt")):
        if time.time() > deadline or proc.poll() is not None:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(f"no checkpoint written: {proc.communicate()}")
        time.sleep(0.2)
    return proc


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_stops_the_workers_at_once_keeps_checkpoints_and_exits_130(tmp_path):
    out = tmp_path / "store"
    proc = _long_sweep(out)
    workers = _workers(proc.pid)
    assert workers
    t0 = time.time()
    os.killpg(proc.pid, signal.SIGINT)                 # Ctrl-C: the whole process group
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        os.killpg(proc.pid, signal.SIGKILL) if proc.poll() is None else None
    took = time.time() - t0
    assert took < 10, (took, err)
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "resume with: symoden-bench run smoke" in lines[0], err
    assert not [k for k in workers if _alive(k)], (workers, err)
    assert list(out.glob("runs/*/checkpoint.pt"))      # kept, for the resumed run
    assert not list(out.glob("runs/*/result.json"))    # and not taken for done


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_stops_the_control_benchmark_and_the_same_command_resumes_it(tmp_path):
    out = tmp_path / "ctl"
    cmd = [sys.executable, "-m", "symoden_bench", "control-bench", "--scenarios",
           "pendulum-swingup-u2", "cartpole-swingup", "acrobot-swingup", "--families", "truth",
           "--controllers", "mppi-lqr", "--n", "10", "--workers", "2", "--no-video", "--quiet",
           "--store",
           str(tmp_path / "none"), "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, preexec_fn=_default_sigint,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 180
    # the pendulum's cell, the shortest, done: its record's result.json (written last)
    while not list(out.glob("runs/*/result.json")):
        if time.time() > deadline or proc.poll() is not None:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(f"no cell finished: {proc.communicate()}")
        time.sleep(0.2)
    workers = _workers(proc.pid)
    assert workers
    t0 = time.time()
    os.killpg(proc.pid, signal.SIGINT)                 # Ctrl-C, the others still running
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        os.killpg(proc.pid, signal.SIGKILL) if proc.poll() is None else None
    assert time.time() - t0 < 15, err
    assert proc.returncode == 130, (err, signal.getsignal(signal.SIGINT))
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "resume with: symoden-bench control-bench" in lines[0], err
    assert not [k for k in workers if _alive(k)], (workers, err)
    done, = out.glob("runs/*/result.json")
    assert done.parent.name.startswith("pendulum-swingup-u2.truth.mppi-lqr.n10.")
    assert not (out / "report").exists()
    kept = done.read_text()
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    ran = [line for line in again.stdout.splitlines() if "/ truth / mppi-lqr: reached" in line]
    assert len(ran) == 2 and not any("pendulum" in line for line in ran), again.stdout
    assert done.read_text() == kept and len(list(out.glob("runs/*"))) == 3      # not redone
    cells = json.loads((out / "report" / "results.json").read_text())["control_cells"]["cells"]
    assert [c["reached"] for c in cells] == [10, 10, 10]      # held: 10, 9 (cartpole), 10


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_their_sweep_and_hold_the_store_until_then(tmp_path):
    out = tmp_path / "store"
    proc = _long_sweep(out)
    workers = _workers(proc.pid)
    proc.kill()                                        # the sweep's process only, not its group
    proc.wait()
    deadline = time.time() + 10
    while [k for k in workers if _alive(k)] and time.time() < deadline:
        time.sleep(0.1)
    left = [k for k in workers if _alive(k)]
    for k in left:
        os.kill(k, signal.SIGKILL)
    assert not left, "workers outlived their sweep"
    # a worker that still held the store would make the next sweep wait, then refuse
    with open(out / ".workers.lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_SH)
        with pytest.raises(StoreError, match="workers of an earlier sweep"):
            runner._wait_for_workers(out, timeout=0.3)
    runner._wait_for_workers(out, timeout=0.3)


# --- names that become paths, scores that would be nonsense ------------------------------------

def _predictions(tmp_path, scale=None):
    import numpy as np

    from symoden_bench import data, score
    t = score.template("pendulum-qp", n_train=4)
    preds = {k: np.repeat(t[k]["x0"][:, None], t[k]["shape"][1], axis=1)
             for k in data.SPLITS}
    if scale is not None:
        preds["test"] = preds["test"] * 0 + scale
    return str(score.write_predictions(tmp_path / f"p{scale}.npz", preds))


@pytest.mark.parametrize("name", ["x/../../../../ESCAPED", "..", "a b", "", "_x", "x" * 65])
def test_a_score_name_that_is_not_a_plain_name_is_refused_before_any_file(tmp_path, name,
                                                                         capsys):
    from symoden_bench import cli
    work = tmp_path / "a" / "b" / "c" / "d"
    work.mkdir(parents=True)
    rc = cli.main(["score", "--task", "pendulum-qp", "--n-train", "4", "--predictions",
                   _predictions(tmp_path), "--results", str(work / "S"), f"--name={name}"])
    assert rc == 1 and "is not a plain name" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*")) == sorted(
        ["a", "b", "c", "d", f"p{None}.npz"])              # not even the store was made


def test_score_refuses_predictions_whose_error_overflows(tmp_path, capsys):
    from symoden_bench import cli
    rc = cli.main(["score", "--task", "pendulum-qp", "--n-train", "4", "--predictions",
                   _predictions(tmp_path, 1e200), "--results", str(tmp_path / "S")])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "test split's error is inf" in err, err
    assert not (tmp_path / "S" / "runs").exists() or not list((tmp_path / "S" / "runs").iterdir())


def test_score_refuses_a_field_of_the_wrong_shape(tmp_path, capsys):
    import torch

    from symoden_bench import score
    with pytest.raises(ValueError, match=r"returned \(\d+, 1\) for x of shape \(\d+, 2\)"):
        score.score_model(lambda x, u: torch.zeros(len(x), 1, dtype=x.dtype), "pendulum-qp",
                          n_train=4)
    with pytest.raises(ValueError, match="score test.mean is inf"):
        score.check_finite({"test": {"mean": float("inf")}}, "mine")


def test_score_imports_a_field_from_the_current_folder(tmp_path):
    (tmp_path / "myfield.py").write_text(
        "import torch\ndef zero(x, u):\n    return torch.zeros_like(x)\n")
    # as the console script runs it: the current folder is not on sys.path (-I)
    import symoden_bench
    root = str(Path(symoden_bench.__file__).resolve().parents[1])
    cli = [sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, {root!r}); "
           "from symoden_bench.cli import main; sys.exit(main())"]
    r = subprocess.run([*cli, "score", "--task", "pendulum-qp", "--n-train", "4", "--field",
                        "myfield:zero"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([*cli, "score", "--task", "pendulum-qp", "--n-train", "4", "--field",
                        "nosuch:zero"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.startswith("error: --field nosuch:zero: cannot import")
    assert r.stderr.count("\n") == 1


# --- damaged store files: named, set aside, redone ---------------------------------------------

def _one_run_store(tmp_path, extra=()):
    preset = sweep.load("smoke", [*ONE_RUN, "train.epochs=2", *extra])
    out = tmp_path / "store"
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.complete and len(s.finished) == 1
    return preset, out, out / "runs" / s.finished[0]


def _damaged(out: Path) -> dict:
    # a set-aside folder is <id>.<%Y%m%dT%H%M%S>[~k]: the id is all before the last dot (an id's
    # hash may begin with "2", so splitting at ".2" cut a cell's id short, 1 time in 16)
    return {d.name.rsplit(".", 1)[0]: (d / "damaged.txt").read_text()
            for d in (out / "damaged").iterdir()} if (out / "damaged").exists() else {}


DAMAGES = [
    (lambda d: (d / "metrics.json").write_text((d / "metrics.json").read_text()[:50]),
     "metrics.json does not match its SHA-256"),
    (lambda d: (d / "model.pt").write_bytes((d / "model.pt").read_bytes()[:100]),
     "model.pt does not match its SHA-256"),
    (lambda d: (d / "result.json").write_text("[]"), "result.json does not hold the keys status"),
    (lambda d: (d / "result.json").write_text("{}"), "result.json does not hold the keys status"),
    (lambda d: (d / "result.json").write_text('{"status": "fini'), "result.json is not valid"),
]


def test_a_damaged_finished_run_is_named_set_aside_and_redone(tmp_path, capsys):
    """Five runs (seeds 0-4), each damaged in its own way, one sweep to repair them all."""
    preset = sweep.load("smoke", [*ONE_RUN, "train.epochs=2", "sweep.seeds=[0, 1, 2, 3, 4]"])
    out = tmp_path / "store"
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.complete and len(s.finished) == len(DAMAGES)
    runs = [out / "runs" / spec.id for spec in preset.runs()]
    first = {d.name: json.loads((d / "result.json").read_text())["started"] for d in runs}
    for d, (damage, _) in zip(runs, DAMAGES):
        damage(d)
    capsys.readouterr()
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.complete and sorted(s.finished) == sorted(first) and not s.skipped
    err, aside = capsys.readouterr().err, _damaged(out)
    for d, (_, needle) in zip(runs, DAMAGES):
        assert json.loads((d / "result.json").read_text())["started"] > first[d.name]  # redone
        assert run_problem(d) is None
        assert needle in aside[d.name]                                  # kept aside, named
        assert f"damaged: {d.name}: {needle}" in err


def test_a_run_written_before_checksums_is_checked_by_reading_its_files(tmp_path):
    preset, out, d = _one_run_store(tmp_path)
    state = json.loads((d / "result.json").read_text())
    del state["files"]
    (d / "result.json").write_text(json.dumps(state))
    assert run_problem(d) is None
    (d / "metrics.json").write_text((d / "metrics.json").read_text()[:50])
    assert run_problem(d).startswith("metrics.json is not valid JSON")
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.finished == [d.name] and "metrics.json" in _damaged(out)[d.name]


def test_a_run_whose_model_is_left_out_stays_done_but_one_merely_deleted_is_redone(tmp_path):
    preset, out, d = _one_run_store(tmp_path)
    digest = json.loads((d / "result.json").read_text())["files"]["model.pt"]
    (d / "model.pt").write_bytes((d / "model.pt").read_bytes()[:-1] + b"x")
    with pytest.raises(StoreError, match="does not match its SHA-256"):
        store.leave_out_model(d)                           # a changed model is not vouched for
    preset, out, d = _one_run_store(tmp_path / "again")
    assert store.leave_out_model(d) == digest              # same spec, same bytes
    assert not (d / "model.pt").exists() and run_problem(d) is None
    with pytest.raises(ValueError, match="keeps no models"):
        load_run(d)
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.skipped == [d.name] and not s.finished       # the sound run is not redone
    state = json.loads((d / "result.json").read_text())
    del state["model_left_out"]                            # the model just gone: damaged
    state["files"]["model.pt"] = digest
    (d / "result.json").write_text(json.dumps(state))
    assert run_problem(d) == "model.pt is missing"
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.finished == [d.name] and (d / "model.pt").exists()


def _interrupted_run(tmp_path):
    """A run folder as a sweep leaves it when killed after epoch 15 (checkpoint of epoch 10)."""
    from symoden_bench.train import train
    spec = sweep.load("smoke", [*ONE_RUN, "train.epochs=30"]).runs()[0]
    d = tmp_path / spec.id
    d.mkdir()
    (d / "spec.json").write_text(json.dumps(spec.to_dict()))

    def killed(epoch, model, history):
        if epoch == 15:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        train(spec.config, d, progress=False, on_epoch=killed)
    assert (d / "checkpoint.pt").exists()
    return spec, d


def test_a_damaged_spec_beside_a_checkpoint_does_not_wedge_the_run(tmp_path):
    spec, d = _interrupted_run(tmp_path)
    (d / "spec.json").write_text((d / "spec.json").read_text()[:30])
    result = runner.execute(spec.to_dict(), str(d), 1)
    assert result["status"] == "finished", result
    log = (d / "log.txt").read_text()
    assert "spec.json beside the checkpoint is damaged" in log
    assert "resumed from the checkpoint of epoch 10" in log
    assert any("spec.json" in n for n in result["notes"])


def test_a_bit_flipped_checkpoint_is_never_resumed(tmp_path):
    from symoden_bench import train
    spec, d = _interrupted_run(tmp_path)
    raw = bytearray((d / "checkpoint.pt").read_bytes())
    raw[len(raw) // 2] ^= 0x10
    (d / "checkpoint.pt").write_bytes(bytes(raw))
    with pytest.raises(train.CheckpointError, match="does not match its SHA-256"):
        train.load_checkpoint(d / "checkpoint.pt")
    result = runner.execute(spec.to_dict(), str(d), 1)
    assert result["status"] == "finished"
    assert "resumed" not in (d / "log.txt").read_text()                 # trained afresh
    assert any("does not match its SHA-256" in n for n in result["notes"])
    assert (d / "checkpoint-damaged.pt").read_bytes() == bytes(raw)     # kept, aside


def test_a_damaged_cell_or_model_is_set_aside_and_its_cell_redone(tmp_path):
    # a preset's control cell is a record of the store like a run: a cut episodes.npz is named,
    # set aside and the cell run again; a truncated model is retrained, and the cell then names
    # the new model file's SHA-256
    extra = ['sweep.tasks=["pendulum-embed"]', 'sweep.models=["symoden"]',
             'control.scenarios=["pendulum-swingup"]', "control.n=2", "control.video=false"]
    preset, out, d = _one_run_store(tmp_path, extra)
    cell, = [c for c in (out / "runs").iterdir() if c.name.startswith("pendulum-swingup.")]
    before = json.loads((cell / "result.json").read_text())["row"]
    (cell / "episodes.npz").write_bytes((cell / "episodes.npz").read_bytes()[:300])
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.complete and s.skipped == [d.name] and s.controlled == [cell.name]
    assert "episodes.npz does not match its SHA-256" in _damaged(out)[cell.name]
    assert json.loads((cell / "result.json").read_text())["row"] == {
        **before, "ms_per_step": json.loads((cell / "result.json").read_text())["row"][
            "ms_per_step"]}                              # the same episodes, run again
    spec = json.loads((cell / "spec.json").read_text())["cell"]
    assert spec["model"] == {"store": ".", "run": d.name,        # its own store: it moves with it
                             "sha256": file_sha256(d / "model.pt")}
    (d / "model.pt").write_bytes((d / "model.pt").read_bytes()[:200])
    s = runner.run_sweep(preset, out, workers=1, threads=1, progress=False)
    assert s.complete and s.finished == [d.name]
    assert "model.pt" in _damaged(out)[d.name]
    now, = s.controlled
    assert json.loads((out / "runs" / now / "spec.json").read_text())["cell"]["model"][
        "sha256"] == file_sha256(d / "model.pt")


# --- one run per folder ------------------------------------------------------------------------

def _train(out, *extra):
    from symoden_bench import cli
    return cli.main(["train", "--task", "pendulum-qp", "--model", "naive", "--n-train", "4",
                     "--epochs", "2", "--quiet", "--out", str(out), *extra])


def test_train_over_a_run_of_another_config_refuses_without_force_and_never_mixes(tmp_path,
                                                                                  capsys):
    out = tmp_path / "R"
    assert _train(out) == 0
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    assert "metrics.json" in first
    capsys.readouterr()
    assert _train(out, "--epochs", "3", "--no-evaluate") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a run of another config (it differs in epochs)" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == first        # untouched
    assert _train(out, "--epochs", "3", "--no-evaluate", "--force") == 0
    names = {p.name for p in out.iterdir()}
    assert "metrics.json" not in names and "evaluation.png" not in names   # none of the first's
    assert json.loads((out / "config.json").read_text())["config"]["epochs"] == 3
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    assert _train(tmp_path / "mine", "--force") == 1                       # not a run folder
    assert (tmp_path / "mine" / "notes.txt").read_text() == "mine"


def test_resume_of_a_finished_run_says_so_and_leaves_it(tmp_path, capsys):
    out = tmp_path / "R"
    assert _train(out, "--no-evaluate") == 0
    model = (out / "model.pt").read_bytes()
    capsys.readouterr()
    assert _train(out, "--no-evaluate", "--resume") == 0
    assert "this run already finished (2 epochs); nothing to resume" in capsys.readouterr().out
    assert (out / "model.pt").read_bytes() == model
    assert _train(out, "--no-evaluate") == 1          # the same config again: only with --force
    assert "already holds a finished run" in capsys.readouterr().err


# --- numbers that would come back wrong quietly ------------------------------------------------

@pytest.mark.parametrize("blowup", [float("inf"), 1e200])
def test_a_model_whose_evaluation_blows_up_is_recorded_as_diverged(tmp_path, monkeypatch, blowup):
    """A loss that stays finite but huge (7e15) gives a model whose predictions overflow: the run
    is diverged, with the reason, not failed (retried forever) nor finished with an inf score."""
    from symoden_bench import metrics
    rollout = metrics.rollout
    monkeypatch.setattr(metrics, "rollout", lambda *a, **k: rollout(*a, **k) * blowup)
    spec = sweep.load("smoke", [*ONE_RUN, "train.epochs=2"]).runs()[0]
    result = runner.execute(spec.to_dict(), str(tmp_path / spec.id), 1)
    assert result["status"] == "diverged", result
    assert "its evaluation is not finite" in result["reason"]
    assert "final loss" in result["reason"] and "split" in result["reason"]
    assert json.loads((tmp_path / spec.id / "status.json").read_text())["status"] == "diverged"


# --- simulate: MuJoCo's warnings and states out of range ---------------------------------------

def test_simulate_raises_where_mujoco_would_reset_the_state_or_zero_the_control():
    from symoden_bench import systems
    s = systems.load("cartpole")
    q0, v0 = [[0.0, 0.1], [0.0, 0.2]], [[0.0, 0.0], [0.0, 0.0]]
    q, v = s.simulate(q0, v0, [[1.0], [-1.0]], 5, 0.02)                 # fine
    u = [[1.0], [1e11]]
    with pytest.raises(ValueError, match=r"u of sample 1 at step 0 .* beyond the 1e\+10 MuJoCo"):
        s.simulate(q0, v0, u, 5, 0.02)
    with pytest.raises(FloatingPointError, match="sample 1 at step 0"):  # MuJoCo's BADQPOS
        s.simulate(q0, v0, [[1.0], [1e9]], 5, 0.02)
    with pytest.raises(ValueError, match=r"v0\[1, 1\] = 1e\+09 is beyond the range"):
        s.simulate(q0, [[0.0, 0.0], [0.0, 1e9]], [[1.0], [1.0]], 5, 0.02)
    pendulum = systems.load("pendulum")
    with pytest.raises(FloatingPointError, match=r"sample 1 at step 52 left the range"):
        pendulum.simulate([[0.1], [0.1]], [[0.0], [0.0]], [[1.0], [1e5]], 100, 0.05)
    for dt in (float("nan"), float("inf"), -0.02, 0.0):
        with pytest.raises(ValueError, match="dt"):
            s.simulate(q0, v0, [[1.0], [1.0]], 5, dt)


# --- bad input: one line naming what is wrong, before any work ---------------------------------

@pytest.mark.parametrize("override, needle", [
    ("arch.symoden.bogus=[4]", "arch.symoden: unknown key 'bogus'; symoden takes L, V, g, eps"),
    ("arch.symoden.eps=-1", "arch.symoden.eps must be a finite number > 0"),
    ("arch.naive.hidden=[100000000]", "arch.naive.hidden must be a list of widths in 1..65536"),
    ("train.device=bogus", "device must be cpu, cuda or cuda:N, got 'bogus'"),
    ("sweep.seeds=[100000000000000000000]", "seed must be an integer >= 0 and <= 4294967295"),
    ("sweep.n_train=[100000000]", "n_train must be an integer >= 1 and <= 100000"),
])
def test_bad_overrides_are_refused_when_the_preset_loads(override, needle):
    with pytest.raises(sweep.PresetError, match="smoke.toml: .*" + needle.replace(".", r"\.")
                       .replace("[", r"\[").replace("(", r"\(")):
        sweep.load("smoke", [override])


def test_a_preset_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[sweep]\ndescription = "café"\n'.encode("latin-1"))
    with pytest.raises(sweep.PresetError, match=f"{path}: not UTF-8 text"):
        sweep.load(str(path))


@pytest.mark.parametrize("argv, needle", [
    (["data", "--task", "pendulum-qp", "--n-train", "100000000"],
     "n_train must be an integer >= 1 and <= 100000, got 100000000"),
    (["data", "--task", "pendulum-qp", "--seed", "100000000000000000000"],
     "seed must be an integer >= 0 and <= 4294967295"),
    (["run", "smoke", "--seeds", "100000000000000000000"], "seed must be an integer >= 0 and <="),
    (["run", "smoke", "--set", "train.device=bogus"], "device must be cpu, cuda or cuda:N"),
    (["run", "smoke", "--address", "ray://h:10001"], "--address is the address of a Ray cluster"),
    (["control", "--scenario", "pendulum-swingup", "--K-d", "-1"],
     "K_d must be a finite number >= 0, not -1.0"),
    (["control", "--scenario", "pendulum-swingup", "--K-d", "nan"],
     "K_d must be a finite number >= 0, not nan"),
    (["control", "--scenario", "pendulum-swingup", "--controller", "mppi-lqr"],
     "controller 'mppi-lqr' is not one of scenario pendulum-swingup's: energy-shaping"),
])
def test_bad_options_fail_in_one_line_before_any_work(tmp_path, monkeypatch, capsys, argv,
                                                      needle):
    from symoden_bench import cli
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) in (1, 2)
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and needle in captured.err, captured.err
    assert captured.out == "" and not list(tmp_path.iterdir())     # nothing done, nothing made


# --- a GL backend that cannot work stops only rendering ----------------------------------------

def _gl_cases():
    from symoden_bench import _gl
    cases = [("bogus", "is not a GL backend MuJoCo knows")]
    if not _gl.loads("osmesa"):
        cases.append(("osmesa", "its library (libOSMesa.so.8) does not load"))
    return cases


@pytest.mark.parametrize("backend, why", _gl_cases())
def test_a_bad_mujoco_gl_warns_once_and_stops_only_rendering(tmp_path, backend, why):
    env = {**os.environ, "MUJOCO_GL": backend, "SYMODEN_BENCH_CACHE": str(tmp_path / "cache")}
    env.pop("PYOPENGL_PLATFORM", None)

    def run(*argv):
        return subprocess.run([sys.executable, "-m", "symoden_bench", *argv], env=env,
                              cwd=tmp_path, capture_output=True, text=True)
    warning = f"warning: rendering is unavailable: MUJOCO_GL={backend}"
    r = run("--help")
    assert r.returncode == 0 and r.stderr.count("\n") == 1 and r.stderr.startswith(warning)
    assert why in r.stderr
    r = run("data", "--task", "pendulum-qp", "--n-train", "4", "--quiet")
    assert r.returncode == 0 and r.stderr.count("\n") == 1, r.stderr
    r = subprocess.run([sys.executable, "-c", "import symoden_bench, dm_control.suite"], env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr.count("\n") == 1, r.stderr
    r = run("render", "--task", "pendulum-qp", "--steps", "2", "--out", "v.mp4")
    lines = r.stderr.splitlines()
    assert r.returncode == 1 and len(lines) == 2, r.stderr
    assert lines[1].startswith(f"error: MUJOCO_GL={backend}") and why in lines[1]
    assert not (tmp_path / "v.mp4").exists()


def test_evaluate_of_a_damaged_run_names_the_file(tmp_path, capsys):
    from symoden_bench import cli
    out = tmp_path / "R"
    assert _train(out, "--no-evaluate") == 0
    model = (out / "model.pt").read_bytes()
    (out / "model.pt").write_bytes(model[:300])
    capsys.readouterr()
    assert cli.main(["evaluate", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out / 'model.pt'} cannot be read" in err, err
    (out / "model.pt").write_bytes(model)
    (out / "history.json").write_text('{"loss": [1.0')
    assert cli.main(["evaluate", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out / 'history.json'} is damaged" in err, err
