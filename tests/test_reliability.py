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

from symoden_bench import runner, sweep

ONE_RUN = ['sweep.tasks=["pendulum-qp"]', 'sweep.models=["naive"]']


def _children(pid: int) -> list[int]:
    try:
        return [int(k) for k in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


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
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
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
    workers = _children(proc.pid)
    assert workers
    t0 = time.time()
    os.killpg(proc.pid, signal.SIGINT)                 # Ctrl-C: the whole process group
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        os.killpg(proc.pid, signal.SIGKILL) if proc.poll() is None else None
    assert time.time() - t0 < 10
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "resume with: symoden-bench run smoke" in lines[0], err
    assert not [k for k in workers if _alive(k)]
    assert list(out.glob("runs/*/checkpoint.pt"))      # kept, for the resumed run
    assert not list(out.glob("runs/*/result.json"))    # and not taken for done


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_their_sweep_and_hold_the_store_until_then(tmp_path):
    out = tmp_path / "store"
    proc = _long_sweep(out)
    workers = _children(proc.pid)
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
        with pytest.raises(runner.StoreError, match="workers of an earlier sweep"):
            runner._wait_for_workers(out, timeout=0.3)
    runner._wait_for_workers(out, timeout=0.3)


# --- names that become paths, scores that would be nonsense ------------------------------------

def _predictions(tmp_path, scale=None):
    import numpy as np

    from symoden_bench import score
    t = score.template("pendulum-qp", n_train=4)
    preds = {k: np.repeat(t[k]["x0"][:, None], t[k]["shape"][1], axis=1)
             for k in score.PREDICTION_SPLITS}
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
