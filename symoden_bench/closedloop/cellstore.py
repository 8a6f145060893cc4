"""A control-benchmark cell as a record of a results store, beside the training runs:

    runs/<cell id>/       spec.json (`symoden_bench.runspec.CellSpec`: scenario, family,
                          controller, n, the settings, the model's store, run and SHA-256),
                          provenance.json (code commit, machine, dependencies), cell.json (the
                          row of the table and the cell's other measures), episodes.npz (every
                          episode's arrays and the model's error along its path), result.json
                          (written last: finished or failed, the row, each file's SHA-256),
                          traceback.txt (a failed cell's)

`execute` runs one cell in a worker of `symoden_bench.runner` (the local pool or Ray), so that
cells share the training runs' locks, Ctrl-C, atomic checksummed files and resume. `collect`
reads every cell of a store for its report; `trace` the episode a figure and a video tile show.
"""

from __future__ import annotations

import functools
import json
import shutil
import time
import traceback
import zipfile
from pathlib import Path

import numpy as np
import torch

from symoden_bench import store as _store
from symoden_bench._io import atomic_path, read_json, write_json
from symoden_bench.closedloop import cells
from symoden_bench.closedloop.cells import (CELL_THREADS, MPC_DTYPE, Cell, ModelRun, Trace,
                                            TrainingSupport, committed, jsonable, run_cell)
from symoden_bench.closedloop.episode import Episodes
from symoden_bench.closedloop.scenarios import SCENARIOS, Scenario
from symoden_bench.envs.success import RULE as SUCCESS_RULE
from symoden_bench.runspec import CellSpec, is_cell

REPO = Path(__file__).resolve().parents[2]
"""The repository (or site-packages) this package runs from: model stores inside it are named
relative to it, so that a committed cell's spec is the same on every checkout."""

CELL_FILE, EPISODES_FILE = "cell.json", "episodes.npz"


# --- a cell's spec ------------------------------------------------------------------------------
def spec_of(s: Scenario, family: str, controller: str, mr: ModelRun | None, n: int,
            home=None) -> CellSpec:
    """The `CellSpec` of a planned cell (`symoden_bench.closedloop.cells.plan`): the scenario's
    settings as the cell runs them, and the model's store, run and file hash; a model of the
    store ``home`` that the cell is written to is named ``"."`` (the store moves with it)."""
    from symoden_bench.closedloop.mpc import SIZES
    settings = {"domain": s.domain, "env_task": s.env_task, "options": jsonable(s.options),
                "law": jsonable(s.law), "rule": SUCCESS_RULE, "support": _support_of(mr)}
    if controller == "mppi-lqr":
        settings.update(mpc=jsonable(SIZES.get(s.domain)),
                        mpc_dtype=str(MPC_DTYPE).removeprefix("torch."))
    model = None
    if mr is not None:
        st = mr.file.stat()
        where = _store.store_of_run(mr.path) or mr.path.parent
        same = home is not None and Path(where).resolve() == Path(home).resolve()
        model = {"store": "." if same else _label(where), "run": mr.path.name,
                 "sha256": _sha256(mr.file, st.st_size, st.st_mtime_ns)}
    return CellSpec(s.name, family, controller, n, settings, model)


def preset_cells(preset, out) -> tuple[list, list]:
    """The cells of a preset's [control] section (`symoden_bench.sweep`), as `CellSpec`, with
    the models of its own store ``out`` (its seed-0 runs), and those that cannot run (why)."""
    todo, skipped = cells.plan(list(preset.control), list(preset.models),
                         list(preset.control_controllers) or None, store=out,
                         fully_actuated=None, sac=None,
                         default_controller=not preset.control_controllers)
    todo = [(s, fam, c, mr) for s, fam, c, mr in todo if mr is not None]    # no truth rows
    return [spec_of(s, fam, c, mr, preset.control_n, home=out) for s, fam, c, mr in todo], skipped



def _support_of(mr: ModelRun | None) -> dict:
    """The training data a cell's path is measured against: its model's own (n_train,
    data_seed), the reference data (64, 0) for the truth and a policy."""
    cfg = {} if mr is None or mr.family == "sac" else \
        ((read_json(mr.path / "config.json") or {}).get("config") or {})
    return {"n_train": cfg.get("n_train", 64), "data_seed": cfg.get("data_seed", 0)}


def _label(folder: Path) -> str:
    """``folder`` relative to the repository where it lies in it, else absolute."""
    p = Path(folder).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


@functools.lru_cache(maxsize=None)
def _sha256(path: Path, size: int, mtime_ns: int) -> str:
    """SHA-256 of a model file, read once however many cells use it (size and mtime key the
    cache, so a file rewritten in place is read again)."""
    return _store.file_sha256(path)


def model_folder(model: dict, home=None) -> Path:
    """The run folder of a cell's ``model`` entry: STORE/runs/RUN in a results store, else
    STORE/RUN (a folder of training runs, or of SAC policies); STORE ``"."`` is ``home``, the
    store of the cell."""
    root = Path(home) if model["store"] == "." else committed(model["store"])
    d = root / "runs" / model["run"]
    return d if (root / "store.json").is_file() else root / model["run"]


def scenario_of(c: CellSpec) -> Scenario:
    """The scenario a cell's spec describes (a worker needs no registry to run it)."""
    st = c.settings
    return Scenario(c.scenario, st["domain"], st["env_task"], dict(st["options"]),
                    (c.controller,), (), None, dict(st.get("law", {})))


# --- running one cell ---------------------------------------------------------------------------
_loaded: dict = {}
"""This process's models and training supports, loaded once for all the cells it runs."""


def _model(c: CellSpec, task: str, home: Path):
    if c.model is None:
        return None
    d = model_folder(c.model, home)
    mr = ModelRun(d, c.family, task, True)
    if not mr.file.is_file():
        raise FileNotFoundError(f"the cell's model {mr.file} is missing")
    st = mr.file.stat()
    if _sha256(mr.file, st.st_size, st.st_mtime_ns) != c.model["sha256"]:
        raise ValueError(f"{mr.file} has changed since the cell was planned (its SHA-256 is not "
                         f"the spec's): plan the benchmark again")
    if d not in _loaded:
        _loaded[d] = mr.load()
    return _loaded[d]


def execute(spec: dict, run_dir: str, threads: int) -> dict:
    """Run one cell into ``run_dir`` (a worker of `symoden_bench.runner`); never raises for a
    failure of the cell itself: it is recorded in result.json (and traceback.txt). A cell runs
    on one thread whatever ``threads`` says (`cells.run_cell`: comparable step times)."""
    from symoden_bench import provenance

    run_dir = Path(run_dir)
    c = CellSpec.from_dict(spec)
    if run_dir.exists():                         # an interrupted cell: run again from the start
        for p in run_dir.iterdir():
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json(run_dir / "spec.json", spec)
    torch.set_num_threads(CELL_THREADS)   # as `run_cell` will: the provenance says what ran
    write_json(run_dir / "provenance.json", provenance.record("cpu"))
    t0 = time.time()
    result = {"id": c.id, "started": t0}
    try:
        s = scenario_of(c)
        task = s.model_task
        data = c.settings.get("support", {})
        key = ("support", task, data.get("n_train", 64), data.get("data_seed", 0))
        if key not in _loaded:
            _loaded[key] = TrainingSupport(*key[1:])
        cell = run_cell(s, c.family, c.controller, _model(c, task, run_dir.parent.parent), n=c.n,
                        model_run=None if c.model is None else
                        f"{c.model['store']}/{c.model['run']}", support=_loaded[key])
        known = SCENARIOS.get(c.scenario)      # what it is, kept beside the row, not hashed
        cell.extra["about"] = known.about if known else ""
        write_cell(run_dir, cell)
        result.update(status="finished", row=cell.row)
    except Exception as e:            # recorded, and the benchmark goes on
        (run_dir / "traceback.txt").write_text(traceback.format_exc())
        result.update(status="failed", reason=f"{type(e).__name__}: {e}")
    result["wall_s"] = time.time() - t0
    return _store.write_result(run_dir, result)


def write_cell(run_dir, cell: Cell) -> None:
    """A cell's cell.json (row and measures) and episodes.npz (its episodes and path error)."""
    ep = cell.episodes
    arrays = {f"episodes.{k}": getattr(ep, k) for k in Episodes.ARRAYS}
    arrays.update({f"path.{k}": v for k, v in cell.path.items()})
    with atomic_path(Path(run_dir) / EPISODES_FILE) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    write_json(Path(run_dir) / CELL_FILE, jsonable(
        {"row": cell.row, "extra": cell.extra, "failure": ep.failure, "dt": ep.dt,
         "ms_per_step": ep.ms_per_step, "info": ep.info}))


def read_cell(run_dir) -> Cell:
    """The `Cell` a finished cell record holds; ValueError (one line) where its files cannot
    be read."""
    d = Path(run_dir)
    try:
        spec = CellSpec.from_dict(json.loads((d / "spec.json").read_text()))
        meta = json.loads((d / CELL_FILE).read_text())
        with np.load(d / EPISODES_FILE, allow_pickle=False) as z:
            ep = Episodes(**{k: z[f"episodes.{k}"] for k in Episodes.ARRAYS},
                          failure=meta["failure"], dt=meta["dt"],
                          ms_per_step=meta["ms_per_step"], info=meta["info"])
            trail = {k.removeprefix("path."): z[k] for k in z.files if k.startswith("path.")}
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{d}: not a readable control-benchmark cell ({e})") from None
    return Cell(row=meta["row"], episodes=ep, path=trail, extra=meta["extra"],
                scenario=scenario_of(spec))


# --- the cells of a store -------------------------------------------------------------------------
def collect(store) -> list[dict]:
    """Every cell record of ``store`` (spec.json of a `CellSpec`), one dict each: ``id``,
    ``key`` (scenario, family, controller), ``status`` (as `symoden_bench.store.read_run` reads
    it: finished, failed, unfinished, damaged, mismatched), ``reason``, ``row`` and ``extra``
    (finished cells), ``spec``, ``provenance``, ``started``, ``wall_s``, ``finished_at`` (s since
    the epoch); and ``current``: whether it is the latest finished cell of its key (a cell re-run
    with another model or setting is a new record; the report shows the latest)."""
    out = []
    for d in _store.run_dirs(store):
        spec = read_json(d / "spec.json")
        if not is_cell(spec):
            continue
        rec = _store.read_run(d)
        cell = rec.spec["cell"]
        item = {"id": rec.id, "key": (cell.get("scenario"), cell.get("family"),
                                      cell.get("controller")),
                "status": rec.status, "reason": rec.reason, "spec": cell,
                "provenance": rec.provenance, "row": None, "extra": None,
                "started": (rec.result or {}).get("started", 0.0),
                "wall_s": (rec.result or {}).get("wall_s", 0.0), "current": False}
        item["finished_at"] = item["started"] + item["wall_s"]
        if rec.status == "finished":
            meta = read_json(d / CELL_FILE) or {}
            item["row"], item["extra"] = meta.get("row"), meta.get("extra", {})
            if item["row"] is None:
                item["status"], item["reason"] = "damaged", f"{CELL_FILE} cannot be read"
        out.append(item)
    latest = {}
    for item in out:
        if item["status"] == "finished" and (
                item["key"] not in latest or item["finished_at"] > latest[item["key"]]["finished_at"]):
            latest[item["key"]] = item
    for item in latest.values():
        item["current"] = True
    return out


def trace(store, item: dict) -> Trace | None:
    """Initial state 0 of a finished cell of ``store`` (`collect`'s item), as its figure and video
    tile show it; None where its episodes cannot be read."""
    try:
        return read_cell(Path(store) / "runs" / item["id"]).trace()
    except ValueError:
        return None

