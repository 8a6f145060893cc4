"""The benchmark runner: a preset's runs, executed by a local process pool or by Ray, into a
results store (`symoden_bench.store`: its layout, and when a run counts as done) that survives
interruption.

`run_sweep` skips done runs and redoes any other: a half-finished run continues from its last
checkpoint (every 10 epochs, checksummed), exactly as if it had not stopped, or starts again
where it has none; a damaged run is set aside and redone. ``finished`` and ``diverged`` runs are
kept; ``failed`` ones (an exception, a killed worker) are retried by the next call. Every file is
written atomically, so the report never reads a partial run. Ctrl-C stops the workers at once
and keeps their checkpoints (docs/reliability.md).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
import time
import traceback
import warnings
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

from symoden_bench._io import write_json
from symoden_bench.provenance import cores
from symoden_bench.runfolder import RESUME_FILES, write_status
from symoden_bench.runspec import RunSpec, is_cell
from symoden_bench.store import (TERMINAL, StoreError, add_sweep, end_sweep, open_store,
                                 refuse_mixing, run_problem, run_state, set_aside, write_result)
from symoden_bench.sweep import Preset


def execute(spec: dict, run_dir: str, threads: int) -> dict:
    """Do one record of a store into ``run_dir``: train (and evaluate) a run, or run a
    control-benchmark cell (`symoden_bench.closedloop.cellstore.execute`); never raises for a
    failure of the record itself: it is recorded in result.json (and traceback.txt). Runs in a
    worker process."""
    if is_cell(spec):
        from symoden_bench.closedloop import cellstore
        return cellstore.execute(spec, run_dir, threads)
    return _train(spec, run_dir, threads)


def _train(spec: dict, run_dir: str, threads: int) -> dict:
    import torch

    from symoden_bench import provenance, score
    from symoden_bench.metrics import NonFinite
    from symoden_bench.train import Diverged, train

    torch.set_num_threads(threads)
    peak_scope = _reset_peak()
    run_dir = Path(run_dir)
    s = RunSpec.from_dict(spec)
    checkpoint = run_dir / "checkpoint.pt"
    notes = []
    keep = checkpoint.exists()
    if keep:                  # the checkpoint itself is checked against the config, by `train`
        try:
            keep = json.loads((run_dir / "spec.json").read_text()) == spec
        except (OSError, ValueError) as e:
            notes.append(f"spec.json beside the checkpoint is damaged ({e}): the checkpoint is "
                         f"checked against its own config instead")
    if run_dir.exists():             # a half-finished run: resumed from its checkpoint, if any
        for p in run_dir.iterdir():
            if not (keep and p.name in RESUME_FILES):
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json(run_dir / "spec.json", spec)
    write_json(run_dir / "provenance.json", provenance.record(s.config.device))
    t0 = time.time()
    result = {"id": s.id, "started": t0}
    try:
        with open(run_dir / "log.txt", "w") as log, warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            for note in notes:
                print(note, file=log)
            try:
                run = train(s.config, run_dir, progress=False, resume=keep)
            finally:
                notes += [str(w.message) for w in seen if issubclass(w.category, UserWarning)]
                for w in seen:
                    print(f"warning: {w.message}", file=log)
            resumed = json.loads((run_dir / "config.json").read_text()).get("resumed_at_epoch")
            if resumed is not None:
                print(f"resumed from the checkpoint of epoch {resumed}", file=log)
            print(f"trained: {run.history['loss'][-1]:.4g} final loss, "
                  f"{run.history['wall_s'][-1]:.1f} s", file=log)
            if s.evaluate:
                try:
                    m = score.score_run(run_dir)
                except NonFinite as e:    # a finite but huge loss: a model that blows up
                    reason = (f"trained to a final loss of {run.history['loss'][-1]:.3g}, but "
                              f"its evaluation is not finite: {e}")
                    write_status(run_dir, "diverged", reason=reason)
                    raise Diverged(reason) from None
                print(f"evaluated: test error {m['test']['mean']:.4g}", file=log)
        result.update(status="finished", train_wall_s=run.history["wall_s"][-1])
    except Diverged as e:
        result.update(status="diverged", reason=str(e))
    except Exception as e:                    # recorded, and the sweep goes on
        (run_dir / "traceback.txt").write_text(traceback.format_exc())
        result.update(status="failed", reason=f"{type(e).__name__}: {e}")
    result["wall_s"] = time.time() - t0
    result["peak_rss_MiB"], result["peak_rss_scope"] = _peak_MiB(), peak_scope
    if notes:
        result["notes"] = notes
    return write_result(run_dir, result)


def _reset_peak() -> str:
    """Reset this process's peak resident memory (Linux: ``/proc/self/clear_refs``), so that a
    pool worker's peak after a run is that run's own. Returns what `_peak_MiB` will measure:
    ``"run"``, or ``"process"`` (every run the worker did so far) where it cannot be reset."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return "run"
    except OSError:
        return "process"


def _peak_MiB() -> float:
    """Peak resident memory (MiB) since `_reset_peak`, or of the process where none was."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@dataclass
class Summary:
    """What one `run_sweep` call did: run ids by outcome."""

    total: int
    skipped: list[str] = field(default_factory=list)
    finished: list[str] = field(default_factory=list)
    diverged: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    unfinished: list[str] = field(default_factory=list)
    controlled: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def complete(self) -> bool:
        return not self.unfinished and not self.failed


def _prepare_data(specs: list, progress: bool) -> None:
    """Generate every dataset the records need once, here, before workers race to: a run's
    training data, a cell's model task's (its training support)."""
    from symoden_bench import data
    from symoden_bench.runspec import CellSpec
    needed = {(s.config.task, s.config.n_train, s.config.data_seed) for s in specs
              if isinstance(s, RunSpec)}
    for task, n, seed in sorted(needed):
        data.load(task, n, seed, progress=progress)
    if any(isinstance(s, CellSpec) for s in specs):     # each cell's training support
        from symoden_bench.closedloop.cellstore import scenario_of
        for task, n, seed in sorted({(scenario_of(s).model_task,
                                      s.settings.get("support", {}).get("n_train", 64),
                                      s.settings.get("support", {}).get("data_seed", 0))
                                     for s in specs if isinstance(s, CellSpec)}):
            data.load(task, n, seed, progress=progress)


def run_sweep(preset: Preset, out, *, backend: str = "local", workers: int | None = None,
              threads: int | None = None, address: str | None = None,
              progress: bool = True) -> Summary:
    """Run every run of ``preset`` not yet done in the store ``out``. ``workers`` runs at once
    (default: one per core, or per GPU with ``device = "cuda"``), each with ``threads`` torch
    threads (default: cores // workers). Ray: ``address`` of a cluster, else a local one."""
    t_start = time.perf_counter()
    out = open_store(out)
    refuse_mixing(out, preset)
    with lock(out):
        return _run_sweep(preset, out, backend, workers, threads, address, progress, t_start)


@contextlib.contextmanager
def lock(out: Path, what: str = "sweep"):
    """One ``what`` (a sweep, a control benchmark) at a time per folder: a second one would redo
    the first's unfinished work, and the last to finish would lose the other's. It holds
    ``.lock``; each pool worker of a sweep holds ``.workers.lock`` (shared) for its whole life, so
    the store stays locked until the last worker is gone, even where the sweep's own process was
    killed first."""
    import fcntl
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    f = open(out / ".lock", "a+")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            raise StoreError(f"{out}: another {what} is running on this folder (pid "
                             f"{f.read().strip() or '?'}); wait for it, or stop it and resume "
                             f"with the same command") from None
        _wait_for_workers(out)
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        yield
    finally:
        f.close()


def _wait_for_workers(out: Path, timeout: float = 10.0) -> None:
    """Wait (up to ``timeout`` s) until no worker of an earlier sweep holds ``.workers.lock``:
    workers die with their sweep, within moments; one that does not is refused by name."""
    import fcntl
    with open(out / ".workers.lock", "a+") as w:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(w, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise StoreError(f"{out}: workers of an earlier sweep are still running on "
                                     f"this store (holding {out / '.workers.lock'}); stop them "
                                     f"and resume with the same command") from None
                time.sleep(0.1)
            else:
                fcntl.flock(w, fcntl.LOCK_UN)
                return


def _run_sweep(preset, out, backend, workers, threads, address, progress, t_start) -> Summary:
    summary = run_records(out, preset.name, preset.source, preset.to_dict(), preset.runs(),
                          backend=backend, workers=workers, threads=threads, address=address,
                          progress=progress)
    if preset.control:           # the cells of the preset's control scenarios, from its models
        from symoden_bench.closedloop import cellstore
        specs, not_run = cellstore.preset_cells(preset, out)
        if specs or not_run:
            cells = run_records(out, preset.name, preset.source, preset.to_dict(), specs,
                                backend=backend, workers=workers, address=address,
                                progress=progress, not_run=not_run)
            summary.controlled = cells.finished + cells.skipped
            summary.failed += cells.failed
            summary.unfinished += cells.unfinished
    summary.wall_s = time.perf_counter() - t_start
    return summary


def run_records(out: Path, name: str, source: str, spec: dict, records: list, *,
                backend: str = "local", workers: int | None = None, threads: int | None = None,
                address: str | None = None, progress: bool = True,
                not_run: list | None = None) -> Summary:
    """Do every record of ``records`` (`RunSpec` or `CellSpec`) not yet done in the store
    ``out``, whose lock the caller holds: listed in store.json as a sweep of ``name`` (from
    ``source``, ``spec``; with ``not_run``, the cells that could not be planned and why), done
    ones skipped, damaged ones set aside and redone, the rest on ``backend``."""
    add_sweep(out, name, source, spec, [r.id for r in records], backend, not_run=not_run)
    summary = Summary(total=len(records))
    todo = []
    for r in records:
        d = out / "runs" / r.id
        problem = run_problem(d)
        if problem:
            set_aside(out, d, problem)
        state = run_state(d)
        if state is not None and state["status"] in TERMINAL:
            summary.skipped.append(r.id)
        else:
            todo.append(r)
    cuda = any(getattr(r, "config", None) and r.config.device.startswith("cuda") for r in todo)
    if workers is None:
        if cuda:
            import torch
            workers = max(1, torch.cuda.device_count())
        else:
            workers = cores()
    workers = max(1, min(workers, len(todo) or 1))
    threads = threads or max(1, cores() // workers)
    what = "runs" if all(isinstance(r, RunSpec) for r in records) else "cells"
    say = print if progress else (lambda *a, **k: None)
    say(f"{name}: {len(records)} {what}, {len(summary.skipped)} already done, {len(todo)} to "
        f"run on {backend} ({workers} at a time, {threads} thread(s) each); store {out}")
    if todo:
        _prepare_data(todo, progress)
        runner = _run_ray if backend == "ray" else _run_local
        runner(todo, out, workers, threads, address, summary, progress, cuda, what)
    end_sweep(out, {k: len(getattr(summary, k)) for k in
                    ("skipped", "finished", "diverged", "failed", "unfinished")})
    return summary


def _record(summary: Summary, spec_id: str, result: dict, bar) -> None:
    getattr(summary, result["status"]).append(spec_id)
    if bar is not None:
        bar.update(1)
        bar.set_postfix_str(f"{result['status']}: {spec_id}")
    if (r := result.get("row")):                       # a cell: its verdict on one line
        (print if bar is None else bar.write)(
            f"  {r['scenario']} / {r['family']} / {r['controller']}: reached {r['reached']}/"
            f"{r['n']}, held {r['held']}/{r['n']} ({result['wall_s']:.0f} s)")
    if result["status"] != "finished":
        print(f"  {result['status']}: {spec_id}: {result.get('reason', '')}", file=sys.stderr)
    for note in result.get("notes", []):
        print(f"  note: {spec_id}: {note}", file=sys.stderr)


def _bar(n: int, progress: bool, what: str = "runs"):
    if not progress:
        return None
    from tqdm.auto import tqdm
    return tqdm(total=n, desc=what, unit=what[:-1])


def _run_local(todo, out, workers, threads, address, summary, progress, cuda, what) -> None:
    bar = _bar(len(todo), progress, what)
    ctx = get_context("spawn")
    slots = ctx.Queue()
    for k in range(workers):
        slots.put(k)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                               initargs=(slots, cuda, os.getpid(), str(out / ".workers.lock")))
    pending = {pool.submit(execute, s.to_dict(), str(out / "runs" / s.id), threads): s.id
               for s in todo}
    try:
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                spec_id = pending.pop(fut)
                try:
                    _record(summary, spec_id, fut.result(), bar)
                except BrokenProcessPool:
                    summary.unfinished.append(spec_id)
    except KeyboardInterrupt:
        summary.unfinished.extend(pending.values())
        _stop(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if bar is not None:
            bar.close()


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes that leave Ctrl-C to this one (which stops them
    with `_stop`) and die with it."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                               initializer=_plain_worker_init, initargs=(os.getpid(),))


def _plain_worker_init(parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)


def _stop(pool: ProcessPoolExecutor, grace: float = 5.0) -> None:
    """Stop the pool's workers now (SIGTERM, then SIGKILL after ``grace`` s) and wait until each
    is gone; a run stopped this way keeps its last checkpoint. A second Ctrl-C (or SIGTERM)
    meanwhile is ignored: returning before the workers are gone would release the store's lock
    under them."""
    previous = {n: signal.signal(n, signal.SIG_IGN) for n in (signal.SIGINT, signal.SIGTERM)}
    try:
        procs = list((getattr(pool, "_processes", None) or {}).values())
        for p in procs:
            p.terminate()
        deadline = time.monotonic() + grace
        for p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join()
        pool.shutdown(wait=True, cancel_futures=True)
    finally:
        for n, handler in previous.items():
            signal.signal(n, handler)


_worker_lock = None     # a pool worker's shared hold on the store's .workers.lock, for its life


def _die_with_parent(parent: int) -> None:
    """Ask Linux to SIGTERM this process when its parent dies (``prctl(PR_SET_PDEATHSIG)``), so
    that no worker outlives its sweep, even one killed by SIGKILL."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)     # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:        # the parent died before the request took effect
        os._exit(1)


def _worker_init(slots, cuda: bool, parent: int | None = None,
                 workers_lock: str | None = None) -> None:
    global _worker_lock
    # Ctrl-C goes to the whole process group: the parent handles it and stops the workers, so
    # they do not each print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent is not None:
        _die_with_parent(parent)
    if workers_lock is not None:
        import fcntl
        _worker_lock = open(workers_lock, "a+")
        fcntl.flock(_worker_lock, fcntl.LOCK_SH)
    slot = slots.get()
    if cuda:       # one GPU per worker: before torch initialises CUDA in this process
        visible = os.environ.get("CUDA_VISIBLE_DEVICES")
        ids = visible.split(",") if visible else [str(i) for i in range(slot + 1)]
        os.environ["CUDA_VISIBLE_DEVICES"] = ids[slot % len(ids)]


def _run_ray(todo, out, workers, threads, address, summary, progress, cuda, what) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("the Ray backend needs Ray: pip install 'symoden-bench[ray]'") from None
    started = not ray.is_initialized()
    if started:
        kwargs = {"address": address} if address else {"num_cpus": workers * threads}
        ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
    remote = ray.remote(num_cpus=threads, num_gpus=1 if cuda else 0)(execute)
    bar = _bar(len(todo), progress, what)
    pending = {remote.remote(s.to_dict(), str((out / "runs" / s.id).resolve()), threads): s.id
               for s in todo}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                spec_id = pending.pop(ref)
                try:
                    _record(summary, spec_id, ray.get(ref), bar)
                except ray.exceptions.RayError as e:      # a worker died: retried next time
                    summary.unfinished.append(spec_id)
                    print(f"  lost: {spec_id}: {e}", file=sys.stderr)
    except KeyboardInterrupt:
        summary.unfinished.extend(pending.values())
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if bar is not None:
            bar.close()
        if started:
            ray.shutdown()
