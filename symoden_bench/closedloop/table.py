"""The control benchmark's folder: which cells to run (`plan`), running them here or in a pool
of processes with resume (`run`), joining folders (`merge`) and the ``control-bench`` command.

    >>> from symoden_bench.closedloop import table
    >>> rows = table.run(["pendulum-swingup-u2"], families=["truth", "symoden"], out="ctl/")
    >>> rows[0]["reached"], rows[0]["held"]
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import shutil
import sys
import zipfile
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np

from symoden_bench import models
from symoden_bench import store as _store
from symoden_bench.closedloop import CONTROLLERS
from symoden_bench.closedloop.cells import (FAMILIES, FULLY_ACTUATED_MODELS, MODEL_FREE,
                                            MPC_DTYPE, N_DEFAULT, REFERENCE_STORE, ROW_KEYS,
                                            SAC_MODELS, SUCCESS_RULE, TRACES,
                                            BenchError, Cell, TrainingSupport, jsonable,
                                            find_models, load_traces, run_cell, save_traces)
from symoden_bench.closedloop import cells
from symoden_bench.closedloop.episode import Episodes
from symoden_bench.closedloop.model import ModelLacks, TaskMismatch, capabilities_of
from symoden_bench.closedloop.scenarios import SCENARIOS, Scenario


def plan(scenarios=None, families=None, controllers=None, store=REFERENCE_STORE, runs=()):
    """The cells to run, as (scenario, family, controller, ModelRun or None), and those that
    cannot run, as dicts with ``why`` ('missing' or 'refused') and ``reason`` (one line each).
    Unknown names raise BenchError."""
    scenarios = list(scenarios or SCENARIOS)
    try:       # any registered family, or 'module:Class', beside the default rows' FAMILIES
        families = [f if f in ("truth", *MODEL_FREE) else models.resolve(f)
                    for f in families or ()]
    except models.FamilyError as e:
        raise BenchError(str(e)) from None
    for name, known, what in ((scenarios, SCENARIOS, "scenario"),
                              (families, ("truth", *MODEL_FREE, *models.names()), "family"),
                              (controllers or (), (*CONTROLLERS, *MODEL_FREE.values()),
                               "controller")):
        bad = [x for x in name if x not in known]
        if bad:
            raise BenchError(f"unknown {what}(s) {', '.join(map(repr, bad))}; known: "
                             f"{', '.join(known)}")
    found = find_models(store, runs)
    if store == REFERENCE_STORE and not (cells.committed(store) / "runs").is_dir():
        print(f"note: the reference models ({REFERENCE_STORE}) are not in this installation "
              f"(a wheel has no docs/results): give --store DIR or --runs RUN_DIR",
              file=sys.stderr)
    todo, skipped = [], []
    for sname in scenarios:
        s = SCENARIOS[sname]
        fams = [f for f in (families or s.families or FAMILIES)
                if s.families is None or f in s.families]
        for f in families or ():
            if f not in fams:
                skipped.append({"scenario": sname, "family": f, "controller": "-",
                                "why": "refused", "reason": f"scenario {sname} scores only "
                                f"{', '.join(s.families)}"})
        ctrls = [c for c in (controllers or s.controllers) if c in s.controllers]
        for fam in fams:
            if fam in MODEL_FREE:
                _model_free(s, fam, controllers, found, todo, skipped)
                continue
            mr = None if fam == "truth" else found.get((s.model_task, fam))
            for c in ctrls:
                cell = {"scenario": sname, "family": fam, "controller": c}
                # a refusal is a property of the family, so it holds with or without a model
                lacks = (set() if fam == "truth" else
                         set(CONTROLLERS[c].needs) - capabilities_of(models.get(fam).exposes))
                if lacks:
                    skipped.append({**cell, "why": "refused", "reason":
                                    f"{c} needs {' and '.join(sorted(lacks))}, which the "
                                    f"{fam} family does not learn"})
                elif fam != "truth" and mr is None:
                    skipped.append({**cell, "why": "missing", "reason":
                                    f"no finished seed-0 {fam} model of task {s.model_task} in "
                                    f"{store}, {FULLY_ACTUATED_MODELS}"
                                    + (" or the given runs" if runs else "")})
                else:
                    todo.append((s, fam, c, mr))
    return todo, skipped


def _model_free(s: Scenario, fam: str, controllers, found: dict, todo: list,
                skipped: list) -> None:
    """The cell of a model-free family on scenario ``s``: its policy, on a swing-up only."""
    c = MODEL_FREE[fam]
    if controllers and c not in controllers:
        return
    if "swingup" not in s.tags:
        skipped.append({"scenario": s.name, "family": fam, "controller": c, "why": "refused",
                        "reason": f"a {fam} policy is trained on the swing-up scenarios only"})
        return
    mr = found.get((s.name, fam))
    if mr is None:
        skipped.append({"scenario": s.name, "family": fam, "controller": c, "why": "missing",
                        "reason": f"no finished {fam} policy of scenario {s.name} in "
                                  f"{SAC_MODELS} (train one: symoden-bench sac --scenario "
                                  f"{s.name} --out {SAC_MODELS}/{s.name})"})
    else:
        todo.append((s, fam, c, mr))


_loaded: dict = {}
"""This process's models and training supports, loaded once for all its cells."""


def _cell(s, fam, c, mr, n, model_run):
    """One cell of `run` (in this process or a worker's); a refusal is returned, not raised."""
    if ("support", s.model_task) not in _loaded:
        _loaded["support", s.model_task] = TrainingSupport(s.model_task)
    model = None
    if mr is not None:
        if mr.path not in _loaded:
            _loaded[mr.path] = mr.load()
        model = _loaded[mr.path]
    try:
        return run_cell(s, fam, c, model, n=n, model_run=model_run,
                        support=_loaded["support", s.model_task])
    except (ModelLacks, TaskMismatch, BenchError) as e:
        return e


PARTIAL = ".cells"
"""The folder (inside a benchmark folder) of the cells a run has finished, one npz each, named by
a digest of the cell's settings and model: the same command, interrupted, resumes from them. It
is removed once the benchmark folder is written."""
_EPISODE_ARRAYS = Episodes.ARRAYS


def _digest(job) -> str:
    """What a cell's result depends on besides the code: its scenario, family, controller, n,
    the MPC sizes and the model's bytes."""
    s, fam, c, mr, n, _ = job
    h = hashlib.sha256(json.dumps(
        {"scenario": s.name, "domain": s.domain, "env_task": s.env_task,
         "options": jsonable(s.options), "law": jsonable(s.law), "family": fam,
         "controller": c, "n": n, "rule": SUCCESS_RULE, "mpc_dtype": str(MPC_DTYPE),
         "mpc": _mpc_sizes().get(s.domain) if c == "mppi-lqr" else None},
        sort_keys=True).encode())
    if mr is not None:
        f = mr.file
        st = f.stat()
        h.update(_model_digest(f, st.st_size, st.st_mtime_ns))
    return h.hexdigest()[:20]


@functools.lru_cache(maxsize=None)
def _model_digest(path: Path, size: int, mtime_ns: int) -> bytes:
    """SHA-256 of a model file, read once however many cells use it (size and mtime key the
    cache, so a file rewritten in place is read again)."""
    return hashlib.sha256(path.read_bytes()).digest()


def _save_cell(path: Path, cell: Cell) -> None:
    from symoden_bench._io import atomic_path
    ep = cell.episodes
    arrays = {f"episodes.{k}": getattr(ep, k) for k in _EPISODE_ARRAYS}
    arrays.update({f"path.{k}": v for k, v in cell.path.items()})
    arrays["meta"] = np.array(json.dumps(jsonable(
        {"row": cell.row, "extra": cell.extra, "failure": ep.failure, "dt": ep.dt,
         "ms_per_step": ep.ms_per_step, "info": ep.info})))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)


def _load_cell(path: Path, scenario: Scenario) -> Cell | None:
    """The cell `_save_cell` wrote to ``path``; None where it is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            ep = Episodes(**{k: z[f"episodes.{k}"] for k in _EPISODE_ARRAYS},
                          failure=meta["failure"], dt=meta["dt"],
                          ms_per_step=meta["ms_per_step"], info=meta["info"])
            trail = {k.removeprefix("path."): z[k] for k in z.files if k.startswith("path.")}
        return Cell(row=meta["row"], episodes=ep, path=trail, extra=meta["extra"],
                    scenario=scenario)
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile):
        return None


def _cells(jobs, workers: int, partial: Path) -> list:
    """`_cell` of each job, in order: here (workers 1), or in a pool of ``workers`` processes,
    the MPC cells of the learned models (the longest) started first; each finished cell saved
    in ``partial``, and one already there (an interrupted run's) kept. One line per cell."""
    got = [None] * len(jobs)
    paths = [partial / f"{_digest(j)}.npz" for j in jobs]

    def finish(i, result, note=""):
        if not isinstance(result, Exception):
            if not note:
                _save_cell(paths[i], result)
            r = result.row
            print(f"  {r['scenario']} / {r['family']} / {r['controller']}: reached "
                  f"{r['reached']}/{r['n']}, held {r['held']}/{r['n']} ({result.extra['wall_s']:.0f} s, {r['ms_per_step']:.3g} ms per "
                  f"step per episode){note}", flush=True)
        got[i] = result

    for i, j in enumerate(jobs):
        kept = _load_cell(paths[i], j[0]) if paths[i].exists() else None
        if kept is not None:
            finish(i, kept, note=", kept from an interrupted run")
        elif paths[i].exists():           # damaged: kept aside for a look, and run again
            aside = paths[i].with_suffix(".damaged")
            paths[i].replace(aside)
            print(f"  damaged: {paths[i]} cannot be read: set aside as {aside.name}, the cell "
                  f"is run again", file=sys.stderr)
    todo = [i for i in range(len(jobs)) if got[i] is None]
    if workers <= 1 or len(todo) <= 1:
        for i in todo:
            finish(i, _cell(*jobs[i]))
        return got
    from symoden_bench import runner
    todo.sort(key=lambda i: (jobs[i][2] != "mppi-lqr", jobs[i][1] == "truth"))
    pool = runner.worker_pool(workers)
    try:
        futures = {pool.submit(_cell, *jobs[i]): i for i in todo}
        for fut in as_completed(futures):
            finish(futures[fut], fut.result())
        return got
    except KeyboardInterrupt:
        runner._stop(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _rel(p: Path) -> str:
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def run(scenarios=None, families=None, controllers=None, out="control-bench", *,
        n: int = N_DEFAULT, store=REFERENCE_STORE, runs=(), video: bool = True,
        workers: int = 1) -> list[dict]:
    """Run the benchmark's cells and write ``out``/results.json ({"rows": [...]}, ROW_KEYS),
    ``out``/cells.json (per cell: settings, failures, prediction error along the path, missing
    and refused cells with why), TRACES and the report
    (`symoden_bench.closedloop.page`), the cells run by ``workers`` processes (each cell
    on one thread). Interrupted, the same call resumes from the cells it finished (PARTIAL).
    Returns the rows."""
    from symoden_bench import runner

    out = Path(out)
    todo, skipped = plan(scenarios, families, controllers, store, runs)
    if not todo:
        raise BenchError("nothing to run, every cell is refused or has no model: " + "; ".join(
            f"{c['scenario']}/{c['family']}/{c['controller']}: {c['reason']}" for c in skipped)
            if skipped else "nothing to run")
    _check_out(out, todo)
    with runner.lock(out, "control benchmark"):
        return _run(out, todo, skipped, n, video, workers)


def _check_out(out: Path, todo) -> None:
    """Refuse an ``out`` whose finished benchmark holds cells this run would not write: its
    results.json would be replaced by this run's, and those cells lost."""
    old = _store.read_json(out / "results.json") if out.is_dir() else None
    if out.exists() and not out.is_dir():
        raise BenchError(f"--out {out} is a file, not a folder")
    if old is None:
        return
    rows = old.get("rows", []) if isinstance(old, dict) else []
    ours = {(s.name, fam, c) for s, fam, c, _ in todo}
    lost = [r for r in rows if isinstance(r, dict) and
            (r.get("scenario"), r.get("family"), r.get("controller")) not in ours]
    if lost:
        raise BenchError(f"{out} already holds a control benchmark with {len(lost)} cell(s) "
                         f"this run would drop (e.g. {lost[0].get('scenario')} / "
                         f"{lost[0].get('family')} / {lost[0].get('controller')}); choose a "
                         f"new --out")


def _run(out: Path, todo, skipped, n, video, workers) -> list[dict]:
    from symoden_bench.closedloop import page as bench_report
    from symoden_bench._io import write_json

    jobs = [(s, fam, c, mr, n, None if mr is None else _rel(mr.path)) for s, fam, c, mr in todo]
    cells = []
    got_cells = _cells(jobs, workers, out / PARTIAL)
    for job, got in zip(jobs, got_cells):
        s, fam, c, mr = job[:4]
        if isinstance(got, (ModelLacks, TaskMismatch, BenchError)):
            skipped.append({"scenario": s.name, "family": fam, "controller": c,
                            "why": "refused", "reason": str(got)})
            continue
        cell = got
        cell.extra["reference_model"] = None if mr is None else mr.reference
        cells.append(cell)
    if not cells:
        raise BenchError("no cell ran, every one was refused: " + "; ".join(
            f"{c['scenario']}/{c['family']}/{c['controller']}: {c['reason']}" for c in skipped))
    rows = [{k: cell.row[k] for k in ROW_KEYS} for cell in cells]
    results = {"rows": rows}
    details = {
        "success_rule": SUCCESS_RULE, "n": n, "seeds": list(range(n)),
        "scenarios": {s.name: {"domain": s.domain, "env_task": s.env_task,
                               "options": jsonable(s.options), "law": jsonable(s.law),
                               "about": s.about}
                      for s in {c.scenario.name: c.scenario for c in cells}.values()},
        "mpc_sizes": _mpc_sizes(), "mpc_dtype": str(MPC_DTYPE).removeprefix("torch."),
        "cells": [{**{k: c.row[k] for k in ("scenario", "family", "controller")}, **c.extra}
                  for c in cells],
        "not_run": skipped}
    traces = [c.trace() for c in cells]
    save_traces(out / TRACES, traces)
    details["figures"], details["videos"] = bench_report.assets(out, traces, video=video)
    write_json(out / "results.json", results)
    write_json(out / "cells.json", details)
    bench_report.page(out, results, details)
    for job in jobs:             # this run's cells only: another selection's stay to resume
        (out / PARTIAL / f"{_digest(job)}.npz").unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        (out / PARTIAL).rmdir()                            # where no other run's cells are left
    return rows


def merge(sources, out, drop=(), video: bool = True) -> list[dict]:
    """One benchmark folder ``out`` from the folders ``sources`` that `run` wrote (with the same
    n and success rule), e.g. scenarios or families run apart: rows, cells and traces together
    (a cell in several sources: the last one's), a cell run in one source no longer listed as
    not run in another, and per scenario one path figure and (with ``video``) one video of all
    its cells, drawn anew from the traces. A scenario with a cell from a folder without traces
    (written before they were kept) keeps instead every source's figures and videos of it, each
    under its own name. ``drop``: (source index, scenario, family, controller) cells left out.
    ``out`` may be one of the sources; a scenario whose cells all come from it unchanged keeps
    its figure and video as they are (a video grid takes minutes to draw). Returns the rows."""
    import tempfile

    from symoden_bench.closedloop import page as bench_report
    from symoden_bench._io import write_json

    out = Path(out)
    drop = {tuple(d) for d in drop}
    cells, details, not_run, copies = {}, None, [], {}
    origin, before = {}, None               # key -> source index; out's own cells and assets
    for i, src in enumerate(map(Path, sources)):
        r = json.loads((src / "results.json").read_text())
        d = json.loads((src / "cells.json").read_text())
        if before is None and src.resolve() == out.resolve():
            before = {"index": i, "keys": {(w["scenario"], w["family"], w["controller"])
                                           for w in r["rows"]},
                      "figures": d.get("figures", {}), "videos": d.get("videos", {})}
        if details is None:
            details = {**d, "scenarios": {}}
        elif d["n"] != details["n"] or d["success_rule"] != details["success_rule"]:
            raise BenchError(f"{src} was run with another n or success rule than {sources[0]}")
        for k, v in d.items():                  # keys a folder written earlier lacks
            details.setdefault(k, v)
        traces = {t.key: t for t in load_traces(src / TRACES)} if (src / TRACES).exists() \
            else {}
        for row, cell in zip(r["rows"], d["cells"]):
            key = (row["scenario"], row["family"], row["controller"])
            if (i, *key) not in drop:
                cells[key] = (row, cell, traces.get(key))
                origin[key] = i
        not_run += d["not_run"]
        details["scenarios"].update(d["scenarios"])
        for name in d["scenarios"]:
            for kind in ("figures", "videos"):
                default = f"{'path' if kind == 'figures' else 'video'}-{name}."
                listed = d.get(kind, {}).get(name, [default + ("png" if kind == "figures"
                                                                else "mp4")])
                copies.setdefault(name, []).extend(
                    (kind, src / f) for f in _as_list(listed) if (src / f).is_file())
    order = {k: i for i, k in enumerate([*SCENARIOS, *FAMILIES, *CONTROLLERS])}
    keys = sorted(cells, key=lambda key: tuple(order.get(k, len(order)) for k in key))
    rows = [cells[k][0] for k in keys]
    details["cells"] = [cells[k][1] for k in keys]
    kept = {}                                   # one entry a cell, a refusal over a missing model
    for c in not_run:
        key = (c["scenario"], c["family"], c["controller"])
        if key not in cells and (key not in kept or c["why"] == "refused"):
            kept[key] = c
    details["not_run"] = list(kept.values())
    unchanged = _unchanged_assets(out, keys, origin, before, video)
    with tempfile.TemporaryDirectory() as tmp:  # the sources' files, before out is rewritten
        staged = {}
        for name, files in copies.items():
            for j, (kind, f) in enumerate(files):
                copy = Path(tmp) / f"{j}-{name}-{f.name}"
                shutil.copy2(f, copy)
                staged.setdefault(name, []).append((kind, f.name, copy))
        out.mkdir(parents=True, exist_ok=True)
        kept_files = {f for assets in unchanged.values() for files in assets.values()
                      for f in files}
        for f in [*out.glob("path-*.png"), *out.glob("video-*.mp4")]:
            if f.name not in kept_files:
                f.unlink()
        traces = [cells[k][2] for k in keys]
        drawn = [n for n in dict.fromkeys(k[0] for k in keys) if n not in unchanged
                 and all(cells[k][2] is not None for k in keys if k[0] == n)]
        details["figures"], details["videos"] = bench_report.assets(
            out, [t for t in traces if t is not None and t.scenario in drawn], video=video)
        for name, assets in unchanged.items():
            details["figures"][name], details["videos"][name] = assets["figures"], \
                assets["videos"]
        save_traces(out / TRACES, [t for t in traces if t is not None])
        for name in [n for n in details["scenarios"] if n not in drawn and n not in unchanged]:
            for kind, fname, f in staged.get(name, []):
                taken = {g for v in (*details["figures"].values(), *details["videos"].values())
                         for g in v}
                dest, k = fname, 0
                while dest in taken:
                    k += 1
                    dest = f"{Path(fname).stem}-{k}{Path(fname).suffix}"
                shutil.copy2(f, out / dest)
                details[kind].setdefault(name, []).append(dest)
    details["scenarios"] = {n: sc for n, sc in details["scenarios"].items()
                            if any(k[0] == n for k in keys)}
    write_json(out / "results.json", {"rows": rows})
    write_json(out / "cells.json", details)
    bench_report.page(out, {"rows": rows}, details)
    return rows


def _unchanged_assets(out: Path, keys, origin: dict, before: dict | None, video: bool) -> dict:
    """scenario -> {"figures": [...], "videos": [...]}: the scenarios of a merge into ``out`` whose
    cells are exactly out's own (none dropped, none added or replaced by another source), with
    their files still in ``out``: their figure and video need no redrawing. A video entry that
    is a note rather than a file (drawn with --no-video) is redrawn when ``video`` asks."""
    if before is None:
        return {}
    found = {}
    for name in dict.fromkeys(k[0] for k in keys):
        ks = {k for k in keys if k[0] == name}
        if ks != {k for k in before["keys"] if k[0] == name} or any(
                origin[k] != before["index"] for k in ks):
            continue
        figures = _as_list(before["figures"].get(name, []))
        videos = _as_list(before["videos"].get(name, []))
        if not figures or not all((out / f).is_file() for f in figures):
            continue
        if video and not (videos and all((out / f).is_file() for f in videos)):
            continue
        found[name] = {"figures": figures, "videos": videos}
    return found


def _as_list(v) -> list:
    return [v] if isinstance(v, str) else list(v)


def _mpc_sizes() -> dict:
    from symoden_bench.closedloop.mpc import SIZES
    return SIZES


def _names(values) -> list | None:
    """Names given as separate words or comma-separated ones; None where not given."""
    if not values:
        return None
    return [w for v in values for w in str(v).split(",") if w.strip()]


def command(scenarios=None, families=None, controllers=None, out="control-bench", *,
            n: int = N_DEFAULT, store=REFERENCE_STORE, runs=(), video: bool = True,
            workers: int = 1) -> int:
    """``symoden-bench control-bench``: run, print one line per cell and per cell not run, and
    return the exit status (0; BenchError for a request that cannot run at all)."""
    rows = run(_names(scenarios), _names(families), _names(controllers), out, n=n, store=store,
               runs=runs, video=video, workers=workers)
    cells = json.loads((Path(out) / "cells.json").read_text())
    for c in cells["not_run"]:
        print(f"  not run: {c['scenario']} / {c['family']} / {c['controller']}: {c['why']}: "
              f"{c['reason']}", file=sys.stderr)
    print(f"{len(rows)} cells: {Path(out) / 'results.json'}, report {Path(out) / 'report.md'}")
    return 0
