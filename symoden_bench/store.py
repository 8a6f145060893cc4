"""The results store: its layout, opening and checking it, the state of each run, reading a run's
records and writing its result, external (scored) entries and the names of control results. The
runner executes runs and writes through this module; the report reads through it.

Layout::

    store.json            format version, package version, the sweeps run into it
    runs/<run id>/        one run: spec.json, provenance.json, config.json, history.json,
                          status.json (training's own state), model.pt, metrics.json,
                          evaluation.png, log.txt,
                          result.json (written last: finished / diverged / failed, and
                          the SHA-256 of every other file; ``model_left_out``, the model's,
                          where the store keeps no models: `leave_out_model`),
                          traceback.txt (a failed run's);
                          driven by hand (``symoden-bench control --run``):
                          control-SCENARIO.json, control-SCENARIO.png, SCENARIO.mp4
    runs/<cell id>/       a control-benchmark cell, SCENARIO.FAMILY.CONTROLLER.nN.DIGEST (from
                          ``control-bench`` or a preset's [control]): spec.json,
                          provenance.json, cell.json, episodes.npz, result.json
                          (`symoden_bench.closedloop.cellstore`)
    runs/<task>.<name>.n<N>.external/   an external model's scores: spec.json, metrics.json,
                          result.json (`add_external`, ``symoden-bench score --results``)
    damaged/<run id>.<time>/  a run set aside because a file of it was damaged (damaged.txt)
    .lock, .workers.lock  held by the sweep (or control benchmark) running on the store, and by
                          each of its workers

A run is done when its ``result.json`` is finished or diverged (`TERMINAL`) and its files match
their checksums (`run_problem`; a damaged run is set aside and redone). ``status.json`` is what
`symoden_bench.train` writes for any run folder, in a store or not; ``result.json`` is the store's
verdict on the run.

    >>> from symoden_bench import store, sweep
    >>> c = store.check("docs/results/hnn", sweep.load("hnn"))
    >>> c.complete, c.missing
    (True, [])
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from symoden_bench._io import inside, read_json, write_json
# a run folder's own names (`symoden_bench.runfolder`), also read here as before they moved
from symoden_bench.runfolder import (  # noqa: F401
    MARKER, RUN_FILES, is_run_file, is_run_folder, mark_run_folder, training_status, write_status)
from symoden_bench.runspec import external_id, is_cell, run_id_of

if TYPE_CHECKING:                     # sweep imports train and torch; a store needs neither
    from symoden_bench.sweep import Preset

FORMAT = 1
"""The store format this version reads and writes (``store.json``'s ``format``)."""

TERMINAL = ("finished", "diverged")
"""The statuses of a done run: kept, never redone."""

CONTROL_BENCH = "control-bench"
"""The name of a sweep of ``symoden-bench control-bench``: cells, which join any store."""


class StoreError(ValueError):
    """A results folder this version cannot use (another format, another preset, not a store)."""


# --- one run of the store ---------------------------------------------------------------------

def store_of_run(run_dir) -> Path | None:
    """The results store whose run ``run_dir`` is (``STORE/runs/ID``), or None."""
    d = Path(run_dir).resolve()
    return d.parent.parent if d.parent.name == "runs" and (
        d.parent.parent / "store.json").is_file() else None


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_result(run_dir, result: dict) -> dict:
    """Write ``result`` as the run's ``result.json``, last, with the SHA-256 of every other file
    of the folder (``files``); returns it."""
    d = Path(run_dir)
    result["files"] = {p.name: file_sha256(p) for p in sorted(d.iterdir())
                       if p.is_file() and not p.name.startswith(".") and p.name != "result.json"}
    write_json(d / "result.json", result)
    return result


def leave_out_model(run_dir) -> str:
    """Remove a done run's ``model.pt``, for a store that keeps its runs' numbers but not their
    models (the stress store: 390 models would be 0.8 GiB): result.json drops it from ``files``
    and keeps its SHA-256 as ``model_left_out``, so the run stays sound (`run_problem`) and says
    which model it scored. The model file must match its recorded SHA-256; returns it."""
    d = Path(run_dir)
    state = read_json(d / "result.json") or {}
    if state.get("status") not in TERMINAL or not isinstance(state.get("files"), dict):
        raise StoreError(f"{d}: not a done run with its files' SHA-256 in result.json")
    if "model_left_out" in state or "model.pt" not in state["files"]:   # or diverged: no model
        return state.get("model_left_out", "")
    digest = state["files"].pop("model.pt")
    if file_sha256(d / "model.pt") != digest:
        raise StoreError(f"{d / 'model.pt'} does not match its SHA-256 in result.json")
    write_json(d / "result.json", {**state, "model_left_out": digest})
    (d / "model.pt").unlink()
    return digest


def run_state(run_dir) -> dict | None:
    """The run's result.json, or None when it has none (never run, running, or interrupted) or
    holds no result (`run_problem` says why)."""
    state = read_json(Path(run_dir) / "result.json")
    return state if isinstance(state, dict) and isinstance(state.get("status"), str) else None


def json_problem(path: Path, keys=()) -> str | None:
    """Why the JSON file ``path`` is not an object holding ``keys``, or None where it is."""
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        return f"{path.name} is missing"
    except (OSError, ValueError) as e:
        return f"{path.name} is not valid JSON ({e})"
    if not isinstance(obj, dict) or any(k not in obj for k in keys):
        return f"{path.name} does not hold {'the keys ' + ', '.join(keys) if keys else 'an object'}"
    return None


def run_problem(run_dir) -> str | None:
    """Why the run in ``run_dir``, done by its result.json, cannot be trusted (a file damaged,
    missing or changed since the run wrote it), or None when it is sound or not done. result.json
    holds the SHA-256 of every other file of the run (``files``); a run written before it did is
    checked by reading its files instead."""
    d = Path(run_dir)
    path = d / "result.json"
    if not path.exists():
        return None
    links = [p.name for p in [d, *d.iterdir()] if p.is_symlink()]
    if links:                             # nothing outside the store is read as the store's
        return f"{links[0]} is a symbolic link: a run's files must be its own"
    problem = json_problem(path, ("status",))
    if problem:
        return problem
    state = json.loads(path.read_text())
    if state["status"] not in (*TERMINAL, "failed"):
        return f"result.json has an unknown status {state['status']!r}"
    if state["status"] == "failed":
        return None                                      # redone anyway
    files = state.get("files")
    if isinstance(files, dict):
        for name, digest in files.items():
            f = d / name
            if Path(name).name != name or not f.is_file():
                return f"{name} is missing"
            if file_sha256(f) != digest:
                return f"{name} does not match its SHA-256 in result.json (damaged or changed)"
        return None
    if state["status"] != "finished":
        return None
    for name, keys in (("config.json", ("config",)), ("status.json", ("status",)),
                       ("history.json", ("loss",))):
        if (problem := json_problem(d / name, keys)):
            return problem
    spec = read_json(d / "spec.json")
    if (d / "metrics.json").exists() or not isinstance(spec, dict) or spec.get("evaluate", True):
        if (problem := json_problem(d / "metrics.json", ("train", "test", "prediction"))):
            return problem
    try:
        import torch
        torch.load(d / "model.pt", map_location="cpu", weights_only=True)["state_dict"]
    except FileNotFoundError:
        return "model.pt is missing"
    except Exception as e:
        return f"model.pt cannot be read ({type(e).__name__}: {e})"
    return None


def set_aside(out, run_dir, reason: str) -> Path:
    """Move a damaged run out of ``runs/`` into ``damaged/`` (with ``damaged.txt``, the reason),
    so that it is redone and never reported; returns where it went."""
    run_dir = Path(run_dir)
    where = Path(out) / "damaged" / f"{run_dir.name}.{time.strftime('%Y%m%dT%H%M%S')}"
    k = 1
    while where.exists():
        where = where.with_name(f"{where.name.split('~')[0]}~{k}")
        k += 1
    where.parent.mkdir(parents=True, exist_ok=True)
    os.replace(run_dir, where)
    (where / "damaged.txt").write_text(reason + "\n")
    print(f"  damaged: {run_dir.name}: {reason}; set aside in {where}, and redone",
          file=sys.stderr)
    return where


# --- the store as a whole ---------------------------------------------------------------------

def open_store(out, create: bool = True) -> Path:
    """The results folder ``out``, checked (or created): raises `StoreError` for a folder of
    another format, naming the file and the key."""
    from symoden_bench import __version__
    out = Path(out)
    meta = out / "store.json"
    if meta.exists():
        try:
            info = json.loads(meta.read_text())
        except json.JSONDecodeError as e:
            raise StoreError(f"{meta}: not valid JSON ({e})") from None
        except UnicodeDecodeError:
            raise StoreError(f"{meta}: not text (not UTF-8)") from None
        if not isinstance(info, dict):
            raise StoreError(f"{meta}: must be a JSON object with keys format, version, sweeps; "
                             f"got a {type(info).__name__}")
        if info.get("format") != FORMAT:
            raise StoreError(f"{meta}: key 'format' is {info.get('format')!r}, this symoden-bench "
                             f"({__version__}) reads format {FORMAT}; use a new results "
                             f"folder (or the version that wrote it: {info.get('version')})")
        problem = _sweeps_problem(info.get("sweeps", "missing"))
        if problem:
            raise StoreError(f"{meta}: {problem}")
        return out
    if not create:
        raise StoreError(f"{out} is not a symoden-bench results folder (no store.json)")
    if out.exists() and any(p.name not in (".gitkeep", ".lock", ".workers.lock")
                            for p in out.iterdir()):
        raise StoreError(f"{out} exists and is not a symoden-bench results folder (no "
                         f"store.json); choose an empty or new folder")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    write_json(meta, {"format": FORMAT, "version": __version__, "sweeps": []})
    return out


def _sweeps_problem(sweeps) -> str | None:
    """What is wrong with store.json's ``sweeps``, or None: a list of objects, each with a
    ``preset`` name and a list of ``runs`` ids (and, as `add_sweep` writes it, a ``spec``
    object)."""
    if not isinstance(sweeps, list):
        return f"key 'sweeps' must be a list of sweeps, got {sweeps!r:.60}"
    for i, sw in enumerate(sweeps):
        if not isinstance(sw, dict):
            return f"sweeps[{i}] must be an object, got {sw!r:.60}"
        for key, kind in (("preset", str), ("spec", dict), ("runs", list)):
            if key == "spec" and key not in sw:
                continue
            if not isinstance(sw.get(key), kind):
                return (f"sweeps[{i}]: key {key!r} must be a {kind.__name__}, got "
                        f"{sw.get(key, 'nothing')!r:.60}")
        if not all(isinstance(r, str) for r in sw["runs"]):
            return f"sweeps[{i}]: key 'runs' must list run ids (strings)"
    return None


def info(out) -> dict:
    """The store's ``store.json`` (empty where it is unreadable)."""
    return read_json(Path(out) / "store.json") or {}


def add_sweep(out, name: str, source: str, spec: dict, run_ids: list[str], backend: str,
              not_run: list | None = None) -> None:
    """Record in ``store.json`` a sweep starting now on ``backend``: of the preset ``name`` (from
    the file ``source``, as ``spec``), or of the control benchmark (`CONTROL_BENCH`), with its
    records' ids and, for cells, the ones that could not run and why (``not_run``)."""
    meta = Path(out) / "store.json"
    data = json.loads(meta.read_text())
    sweep = {"preset": name, "source": source, "spec": spec, "runs": run_ids,
             "backend": backend, "started": time.time()}
    if not_run:
        sweep["not_run"] = not_run
    data["sweeps"].append(sweep)
    write_json(meta, data)


def end_sweep(out, counts: dict) -> None:
    """Record in ``store.json`` that the store's last sweep ended now: ``ended``, ``wall_s`` (from
    its start) and ``counts`` (records by outcome)."""
    meta = Path(out) / "store.json"
    data = json.loads(meta.read_text())
    sweep = data["sweeps"][-1]
    sweep["ended"] = time.time()
    sweep["wall_s"] = sweep["ended"] - sweep["started"]
    sweep["counts"] = counts
    write_json(meta, data)


def listed_runs(out) -> list[str]:
    """Every run id the store's sweeps listed, in order, once."""
    return list(dict.fromkeys(i for sw in info(out).get("sweeps", []) for i in sw.get("runs", [])))


def run_dirs(out) -> list[Path]:
    """The run folders of the store, sorted by name."""
    runs = Path(out) / "runs"
    return sorted(d for d in runs.iterdir() if d.is_dir()) if runs.is_dir() else []


@dataclass
class RunRecord:
    """What a run folder holds, read once: ``spec.json``, ``result.json`` (None while the run has
    none), ``config.json`` (training's record: budget, parameters, device), ``provenance.json``
    (code, machine, dependencies of its last sitting; {} where it has none) and, where the run is
    finished and sound, ``metrics.json``. ``status`` is the run's state for a reader: the
    result's, or ``unfinished``, ``mismatched`` (spec.json is not the run its folder names) or
    ``damaged`` (`run_problem`), with ``reason``."""

    path: Path
    spec: dict
    result: dict | None
    config: dict
    provenance: dict
    metrics: dict | None
    status: str
    reason: str

    @property
    def id(self) -> str:
        return self.path.name

    @property
    def external(self) -> dict | None:
        """The external model's description (`add_external`), or None for a run of ours."""
        return self.spec.get("external")


def read_run(run_dir) -> RunRecord:
    """The `RunRecord` of the run folder ``run_dir``: a mismatched or damaged run is warned of
    on stderr, named by its file."""
    d = Path(run_dir)
    spec = read_json(d / "spec.json") or {}
    result = read_json(d / "result.json")
    status = result["status"] if result else "unfinished"
    reason = (result or {}).get("reason", "")
    run_id = run_id_of(spec) if spec.get("config") and "external" not in spec else d.name
    problem = run_problem(d) if result else None
    if run_id != d.name:
        status, reason = "mismatched", f"spec.json is run {run_id}"
        print(f"warning: {d / 'spec.json'}: its run's id is {run_id}, not the folder's name; "
              f"the run is reported as mismatched", file=sys.stderr)
    elif problem:
        status, reason = "damaged", problem
        print(f"warning: {d}: {problem}; the run is reported as damaged (rerun the sweep to "
              f"redo it)", file=sys.stderr)
    metrics = read_json(d / "metrics.json") if status == "finished" else None
    return RunRecord(path=d, spec=spec, result=result, config=read_json(d / "config.json") or {},
                     provenance=read_json(d / "provenance.json") or {}, metrics=metrics,
                     status=status, reason=reason)


def external_entry(out, *, name: str, task: str, n_train: int, data_seed: int,
                   replace: bool = False) -> Path:
    """The folder of external model ``name``'s entry in the store ``out``; refused (StoreError)
    where it exists, unless ``replace``."""
    from symoden_bench._io import check_name
    check_name(name, "--name")
    out = Path(out)
    d = inside(out / "runs", out / "runs" / external_id(task, name, n_train, data_seed))
    if d.exists() and not replace:
        raise StoreError(f"{out} already holds {name!r} on {task} (n_train {n_train}, data seed "
                         f"{data_seed}): choose another --name, or pass --replace to replace it")
    return d


def add_external(out, *, name: str, task: str, n_train: int, data_seed: int, source: str,
                 metrics: dict, replace: bool = False) -> Path:
    """Add the scores ``metrics`` of an external model ``name`` (from ``source``: a file or a
    ``MODULE:ATTR``) on ``task`` to the store ``out``, beside our runs in its report; returns
    its folder. An entry of the same id is replaced only with ``replace``."""
    d = external_entry(out, name=name, task=task, n_train=n_train, data_seed=data_seed,
                       replace=replace)
    d.mkdir(parents=True, exist_ok=True)
    write_json(d / "spec.json", {"external": {"name": name, "task": task, "source": source},
                                 "config": {"task": task, "model": name, "n_train": n_train,
                                            "data_seed": data_seed, "seed": 0}})
    write_json(d / "metrics.json", metrics)
    write_result(d, {"id": d.name, "status": "finished"})
    return d


# --- control results --------------------------------------------------------------------------

def control_json(run_dir, name: str) -> Path:
    """The summary of the control result ``name`` (a scenario, or a scenario's variant) of a run."""
    return Path(run_dir) / f"control-{name}.json"


def control_plot(run_dir, name: str) -> Path:
    """The states-and-controls plot of the control result ``name`` of a run."""
    return Path(run_dir) / f"control-{name}.png"


def control_video(run_dir, name: str, suffix: str = ".mp4") -> Path:
    """The video of the control result ``name`` of a run (``.mp4`` or ``.gif``)."""
    return Path(run_dir) / f"{name}{suffix}"


def control_results(out, run_ids) -> list[dict]:
    """The closed-loop control results of the runs ``run_ids`` (``control-NAME.json``, written
    by ``symoden-bench control --run``): each summary with the run, the
    result's ``scenario`` name, its ``videos`` and ``plot`` (paths relative to the store)."""
    out = Path(out)
    results = []
    for run_id in run_ids:
        d = out / "runs" / run_id
        for f in sorted(d.glob(control_json("", "*").name)):
            if not own_file(out, f):
                continue
            name = f.stem[len("control-"):]
            videos = sorted(p for p in d.iterdir()
                            if p.suffix in (".mp4", ".gif") and p.stem == name and own_file(out, p))
            plot = control_plot(d, name)
            results.append({"run": run_id, "scenario": name, **(read_json(f) or {}),
                            "videos": [str(v.relative_to(out)) for v in videos],
                            "plot": str(plot.relative_to(out)) if own_file(out, plot) else None})
    return results


def own_file(out, path) -> bool:
    """Whether ``path`` is a plain file of the store ``out``: no symbolic link on the way, and
    inside the store once resolved (a report embeds only such files)."""
    out, p = Path(out), Path(path)
    if not p.is_file() or p.is_symlink() or any(a.is_symlink() for a in p.parents
                                                if out in (a, *a.parents) and a != out):
        return False
    try:
        p.resolve().relative_to(out.resolve())
    except ValueError:
        return False
    return True


# --- a store against a preset -----------------------------------------------------------------

@dataclass
class Check:
    """What a store holds of a preset's runs, by run id."""

    done: list[str] = field(default_factory=list)         # finished or diverged
    missing: list[str] = field(default_factory=list)      # no folder
    unfinished: list[str] = field(default_factory=list)   # a folder without a terminal result
    mismatched: list[str] = field(default_factory=list)   # spec.json is not the preset's run
    extra: list[str] = field(default_factory=list)        # folders of runs the preset lacks

    @property
    def complete(self) -> bool:
        return not (self.missing or self.unfinished or self.mismatched or self.extra)

    @property
    def consistent(self) -> bool:
        """Nothing in the store that is not the preset's (it may still lack runs)."""
        return not (self.mismatched or self.extra)


def refuse_mixing(out, preset: Preset) -> None:
    """Raise `StoreError` if the store ``out`` holds sweeps of a preset of another name, or a run
    folder whose ``spec.json`` is not the run its name says (a hash mismatch): nothing is mixed
    silently."""
    out = Path(out)
    others = sorted({s.get("preset") for s in info(out).get("sweeps", [])}
                    - {preset.name, CONTROL_BENCH, None})
    if others:
        raise StoreError(f"{out} holds runs of preset {', '.join(map(repr, others))}, not "
                         f"{preset.name!r}; use another --out for this preset")
    for d in run_dirs(out):
        spec = read_json(d / "spec.json")
        if spec is None or "external" in spec:
            continue
        run_id = run_id_of(spec)
        if run_id not in (d.name, None):
            raise StoreError(f"{d / 'spec.json'}: its run's id is {run_id}, not the folder's "
                             f"name; move the folder out of {out / 'runs'} or restore its spec")


def check(out, preset: Preset) -> Check:
    """Compare the store ``out`` with ``preset``'s runs: a run is done when its ``result.json``
    is finished or diverged and its ``spec.json`` is exactly the preset's spec of that id (whose
    hash the id carries)."""
    runs = Path(out) / "runs"
    want = {s.id: s.to_dict() for s in preset.runs()}
    c = Check()
    for run_id, spec in want.items():
        d = runs / run_id
        if not d.is_dir():
            c.missing.append(run_id)
        elif read_json(d / "spec.json") != spec:
            c.mismatched.append(run_id)
        elif (run_state(d) or {}).get("status") not in TERMINAL:
            c.unfinished.append(run_id)
        else:
            c.done.append(run_id)
    c.extra = [d.name for d in run_dirs(out) if d.name not in want
               and not is_cell(read_json(d / "spec.json"))]
    return c
