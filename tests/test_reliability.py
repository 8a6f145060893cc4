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
