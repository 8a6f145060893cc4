"""The control benchmark: every family's learned model drives the true MuJoCo system through
each controller that can use it, the true model's controllers as the ceiling.

    >>> from symoden_bench.controllers import bench
    >>> rows = bench.run(["pendulum-swingup-u2"], families=["truth", "symoden"], out="ctl/")
    >>> rows[0]["successes"], rows[0]["success_ci"]

A scenario (`SCENARIOS`) names an environment of `symoden_bench.envs`, its options and its start
distribution (the environment's: the start q0 plus a uniform perturbation of half-width
init_noise on every q and v, one seed per initial state), the controllers that apply and the
families scored. Each (scenario, family, controller) cell runs N seeded initial states in
lockstep (`run_episodes`: one controller call, and for MPC one batched model rollout, per control
step for all N). Success is the one rule of `symoden_bench.controllers.episode` for every
scenario (`SUCCESS_RULE`). Per cell: the success count with its 95% Wilson interval, the medians
over the successful episodes of the time to target, peak |u| and effort (null where none
succeeded), the controller's wall time per control step, and the model's one-step prediction
error along the executed path, with where that path leaves the training data (`path_error`).

Models: the seed-0 run of each (task, family) in a results store (the paper-settings store
``docs/results/paper`` by default), the fully-actuated tasks' in ``docs/results/control-models``
(`FULLY_ACTUATED_MODELS`), or run folders given explicitly; a cell whose model is
absent is reported missing, one whose family lacks what the controller needs is refused (one
line, before any step).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import shutil
import sys
import time
import zipfile
from concurrent.futures import as_completed
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from symoden_bench import models
from symoden_bench import store as _store
from symoden_bench import tasks as _tasks
from symoden_bench.controllers.episode import HOLD_S, SPEED_TOL, TILT_TOL, Episodes, run_episodes
from symoden_bench.controllers.model import (ControlModel, ModelLacks, TaskMismatch,
                                             capabilities_of)
from symoden_bench.controllers.mpc import MPPICatch
from symoden_bench.controllers.shaping import EnergyShapingControl
from symoden_bench.controllers.swingup import SwingUpLQR
from symoden_bench.solvers import rk4_step

SUCCESS_RULE = (f"every link within {TILT_TOL} rad of upright and every |v_i| <= {SPEED_TOL} "
                f"(rad/s, m/s), held {HOLD_S:g} s before the episode ends, with no non-finite or "
                f"over-limit u and no rule of the task broken (the cart within |x| <= 2.4 m)")
"""The one success rule of every scenario."""

N_DEFAULT = 20
"""Initial states per cell (seeds 0 ... N - 1)."""

REFERENCE_STORE = "docs/results/paper"
"""The paper-settings store whose seed-0 runs are the reference models."""

FULLY_ACTUATED_MODELS = "docs/results/control-models"
"""Training run folders (seed 0) of the tasks the paper's table does not train, the
fully-actuated cartpole-fa and acrobot-fa, trained for this benchmark at the budgets that
docs/results/README.md states: found after the store's runs, before any given runs."""

ROW_KEYS = ("scenario", "family", "controller", "model_run", "n", "successes", "success_ci",
            "median_time_to_target_s", "median_peak_abs_u", "median_effort", "ms_per_step")
"""The keys of a row of results.json, in order."""

MPC_DTYPE = torch.float32
"""The MPC rollouts' dtype, for every family (the truth too): float32 costs a learned SymODEN 0.63
of float64's time per control step (17.5 against 27.8 s at 256 samples, 20 states)."""

CONTROLLERS = {"swingup-lqr": SwingUpLQR, "mppi-lqr": MPPICatch,
               "energy-shaping": EnergyShapingControl}
"""Controller name -> class (each takes a ControlModel and u_max; `needs` says what of the
model)."""


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario: ``domain`` and ``env_task`` of `symoden_bench.envs` with its
    ``options`` (u_max, time_limit, q0, init_noise: the start distribution), the ``controllers``
    that apply, the ``families`` scored (None: every family) and, for energy shaping, its
    ``law`` (`symoden_bench.control.SCENARIOS`' of the same name)."""

    name: str
    domain: str
    env_task: str
    options: dict
    controllers: tuple
    families: tuple | None = None
    law: dict = field(default_factory=dict)
    about: str = ""

    @property
    def model_task(self) -> str:
        """The learning task whose models drive it."""
        from symoden_bench.controllers.model import DOMAIN_TASK
        return DOMAIN_TASK[self.domain]


def _fully_actuated(name: str, domain: str, env_task: str, about: str) -> Scenario:
    from symoden_bench import control
    s = control.SCENARIOS[name]
    dt = _tasks.get(s.task).dt
    return Scenario(name, domain, env_task, {"q0": s.q0, "v0": s.v0, "time_limit": s.steps * dt},
                    ("energy-shaping",), ("truth", "symoden"), dict(s.law), about)


SWINGUP = ("swingup-lqr", "mppi-lqr")
SCENARIOS = {
    "pendulum-swingup-u2": Scenario(
        "pendulum-swingup-u2", "pendulum", "swingup", {"u_max": 2.0}, SWINGUP,
        about="from hanging, |u| <= 2 N m (the training range, below the 5 N m gravity torque: "
              "the controller must pump), 10 s"),
    "cartpole-swingup": Scenario(
        "cartpole-swingup", "cartpole", "swingup", {"u_max": 10.0}, SWINGUP,
        about="from hanging, |force| <= 10 N, swing up and balance within |x| <= 2.4 m, 10 s"),
    "acrobot-swingup": Scenario(
        "acrobot-swingup", "acrobot", "swingup", {"u_max": 10.0}, SWINGUP,
        about="from hanging, elbow torque |u| <= 10 N m, 20 s"),
    **{s.name: s for s in (
        _fully_actuated("pendulum-swingup", "pendulum", "swingup",
                        "the paper's fully-actuated pendulum swing-up by energy shaping, "
                        "|u| <= 10 N m, 10 s"),
        _fully_actuated("cartpole-fa-upright", "cartpole-fa", "upright",
                        "the paper's fully-actuated cartpole from (x, phi) = (1 m, 2 rad), 8 s"),
        _fully_actuated("acrobot-fa-upright", "acrobot-fa", "upright",
                        "the paper's fully-actuated acrobot from hanging, 20 s"))},
}
"""The benchmark's scenarios by name; every start perturbed by the environments' init_noise
(0.05 rad or m on q, per s on v)."""

FAMILIES = ("truth", "naive", "geometric", "unstructured", "symoden", "hnn")
"""The families of the default rows (``truth``: the analytic model); ``families=`` takes any
registered family or 'module:Class'."""


class BenchError(ValueError):
    """A request the benchmark cannot run (unknown scenario, family or controller)."""


# --- statistics ---------------------------------------------------------------------------------
def wilson(k: int, n: int, confidence: float = 0.95) -> list[float]:
    """The Wilson score interval [lo, hi] of k successes in n trials (scipy's binomtest)."""
    from scipy.stats import binomtest
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return [float(ci.low), float(ci.high)]


# --- models -------------------------------------------------------------------------------------
@dataclass
class ModelRun:
    """A trained model for a cell: its run folder, family, task, and whether it is a reference
    model (the seed-0 run of the paper-settings store)."""

    path: Path
    family: str
    task: str
    reference: bool

    def load(self):
        from symoden_bench.train import load_run
        return load_run(self.path).model


def find_models(store=REFERENCE_STORE, runs=(), fully_actuated=FULLY_ACTUATED_MODELS) -> dict:
    """(task, family) -> ModelRun: the finished seed-0 runs of the results store ``store`` (as
    `symoden_bench.store.read_run` reads them: a damaged or mismatched run is passed over), the
    seed-0 training run folders in ``fully_actuated`` (reference models too), then the training
    run folders ``runs`` (not reference models; they replace the others of the same cell)."""
    found = {}

    def add(d: Path, cfg: dict, finished: bool, reference: bool) -> None:
        cfg = cfg.get("config") or {}
        if finished and (d / "model.pt").exists() and "task" in cfg and (
                not reference or cfg.get("seed") == 0):
            found[(cfg["task"], cfg["model"])] = ModelRun(d, cfg["model"], cfg["task"], reference)

    if store is not None and (Path(store) / "runs").is_dir():
        for d in _store.run_dirs(store):
            rec = _store.read_run(d)
            add(d, rec.config, rec.status == "finished", True)
    if fully_actuated is not None and Path(fully_actuated).is_dir():
        for d in sorted(Path(fully_actuated).iterdir()):
            if (d / "config.json").exists():
                add(d, _store.read_json(d / "config.json") or {},
                    _store.training_status(d) == "finished", True)
    for d in runs:
        d = Path(d)
        if not (d / "config.json").exists():
            raise BenchError(f"{d} is not a training run folder (no config.json)")
        add(d, _store.read_json(d / "config.json") or {},
            _store.training_status(d) == "finished", False)
    return found


def control_model(scenario: Scenario, family: str, model=None) -> ControlModel:
    """The ControlModel of a cell: the truth, or ``model`` (a trained family of the scenario's
    task; TaskMismatch, one line, for a model of another task)."""
    if family == "truth":
        return ControlModel.truth(scenario.domain)
    return ControlModel.learned(model, scenario.domain)


def controller(scenario: Scenario, name: str, cm: ControlModel):
    """The controller ``name`` of ``scenario`` from ``cm``; ModelLacks (one line) before any
    step where the model lacks what it needs."""
    if name not in scenario.controllers:
        raise BenchError(f"controller {name!r} is not one of scenario {scenario.name}'s: "
                         f"{', '.join(scenario.controllers)}")
    u_max = scenario.options.get("u_max", _env_u_max(scenario))
    if name == "energy-shaping":
        return EnergyShapingControl(cm, u_max, **scenario.law)
    if name == "mppi-lqr":
        return MPPICatch(cm, u_max=u_max, dtype=MPC_DTYPE)
    return CONTROLLERS[name](cm, u_max=u_max)


def _env_u_max(scenario: Scenario):
    from symoden_bench import envs
    return envs.load(scenario.domain, scenario.env_task).task.u_max


# --- the model along the executed path ------------------------------------------------------------
class TrainingSupport:
    """Where the training data are: the distance of a point (x, u) to the nearest training point,
    each coordinate scaled by the training points' standard deviation; a point is ``inside`` when
    that distance is at most ``radius``, the 99th percentile of the test points' distances (the
    test set is drawn like the training set, so 1% of in-distribution points fall outside)."""

    def __init__(self, task_name: str):
        from symoden_bench import data
        ds = data.load(_tasks.get(task_name))

        def points(split):
            x = split.x
            u = np.broadcast_to(split.u[:, None], x.shape[:2] + split.u.shape[-1:])
            return np.concatenate([x, u], -1).reshape(-1, x.shape[-1] + split.u.shape[-1])
        train = points(ds.train)
        self.scale = train.std(0).clip(1e-9)
        self.train = torch.as_tensor(train / self.scale)
        self.radius = float(np.quantile(self.distance(points(ds.test)), 0.99))

    def distance(self, xu: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """Scaled distances (...,) of points xu (..., obs_dim + nu) to the training data (NaN for
        a non-finite point); brute force in chunks (scipy's cKDTree crashed on these data's many
        repeated coordinates)."""
        flat = xu.reshape(-1, xu.shape[-1])
        d = np.full(len(flat), np.nan)
        ok = np.nonzero(np.isfinite(flat).all(-1))[0]
        z = torch.as_tensor(flat[ok] / self.scale)
        for i in range(0, len(ok), chunk):
            d[ok[i:i + chunk]] = torch.cdist(z[i:i + chunk], self.train).min(1).values.numpy()
        return d.reshape(xu.shape[:-1])


def path_error(cm: ControlModel, ep: Episodes, support: TrainingSupport | None = None) -> dict:
    """The model's one-step prediction along the executed path: from each executed x_k under
    the applied u_k, one RK4 step of dt through the model (one batched call for all N x T steps)
    against the true x_{k+1}. Returns ``err`` (N, T), the squared error summed over the
    observation's coordinates (NaN after an episode stopped), ``distance`` (N, T) to the
    training data and ``inside`` (N, T) bool (with ``support``)."""
    x0, x1, u = ep.x[:, :-1], ep.x[:, 1:], ep.u
    N, T, d = x0.shape
    ok = np.isfinite(x0).all(-1) & np.isfinite(x1).all(-1)
    xt = torch.as_tensor(np.where(ok[..., None], x0, 0.0).reshape(-1, d))
    ut = torch.as_tensor(u.reshape(-1, u.shape[-1]))
    with torch.no_grad():
        pred = rk4_step(lambda t, x: cm.field_x(x, ut), 0.0, ep.dt, xt).numpy().reshape(N, T, d)
    err = np.where(ok, ((pred - x1) ** 2).sum(-1), np.nan)
    out = {"err": err}
    if support is not None:
        dist = support.distance(np.concatenate([x0, u], -1))
        out.update(distance=dist, inside=ok & (dist <= support.radius))
    return out


# --- one cell -----------------------------------------------------------------------------------
@dataclass
class Cell:
    """One (scenario, family, controller) run: its row of results.json, its episodes, and the
    model's error along their paths."""

    row: dict
    episodes: Episodes
    path: dict
    extra: dict
    scenario: Scenario

    def trace(self) -> "Trace":
        """Initial state 0 of this cell: what its figure and video tile show."""
        distance = self.path.get("distance")
        return Trace(self.scenario.name, self.scenario.domain, self.row["family"],
                     self.row["controller"], self.extra["dt"], self.episodes.x[0],
                     bool(self.episodes.success[0]), self.path["err"][0],
                     None if distance is None else distance[0], self.extra.get("support_radius"))


@dataclass
class Trace:
    """Initial state 0 of a cell of a scenario on an environment of ``domain``, as its figure and
    video tile show it: the recorded observations x (T + 1, obs_dim) at dt (s), whether it
    succeeded, the model's one-step path error err (T,) and the path's distance (T,) to the
    training data, whose edge is at support_radius (both None without a support).
    `save_traces` and `load_traces` keep them beside results.json (TRACES), so that `merge`
    draws one figure and one video per scenario."""

    scenario: str
    domain: str
    family: str
    controller: str
    dt: float
    x: np.ndarray
    success: bool
    err: np.ndarray
    distance: np.ndarray | None = None
    support_radius: float | None = None

    @property
    def key(self) -> tuple:
        return self.scenario, self.family, self.controller


TRACES = "traces.npz"
"""The file of a benchmark folder that holds its cells' traces."""
_TRACE_ARRAYS = ("x", "err", "distance")


def save_traces(path, traces) -> Path:
    """Write ``traces`` (a list of Trace) to the npz file ``path``, atomically."""
    from symoden_bench._io import atomic_path
    arrays = {}
    for i, t in enumerate(traces):
        arrays[f"{i}.meta"] = np.array(json.dumps({f.name: getattr(t, f.name) for f in fields(t)
                                                   if f.name not in _TRACE_ARRAYS}))
        arrays.update({f"{i}.{k}": getattr(t, k) for k in _TRACE_ARRAYS
                       if getattr(t, k) is not None})
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    return Path(path)


def load_traces(path) -> list[Trace]:
    """The traces `save_traces` wrote to ``path``; BenchError (one line) for a file that is not
    such an npz."""
    try:
        with np.load(path, allow_pickle=False) as z:
            n = len([k for k in z.files if k.endswith(".meta")])
            return [Trace(**json.loads(str(z[f"{i}.meta"])),
                          **{k: z[f"{i}.{k}"] for k in _TRACE_ARRAYS if f"{i}.{k}" in z.files})
                    for i in range(n)]
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
        raise BenchError(f"{path}: not a file of control-benchmark traces ({e})") from None


def run_cell(scenario: Scenario | str, family: str, controller_name: str, model=None, *,
             n: int = N_DEFAULT, model_run: str | None = None,
             support: TrainingSupport | None = None) -> Cell:
    """Run one cell over seeds 0 ... n - 1. Refusals (TaskMismatch, ModelLacks, BenchError) are
    raised before any step."""
    s = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise BenchError(f"n must be an integer >= 1, got {n!r}")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)             # every cell on one thread: comparable step times
    try:
        cm = control_model(s, family, model)
        ctrl = controller(s, controller_name, cm)
        t0 = time.perf_counter()
        ep = run_episodes(ctrl, s.domain, s.env_task, seeds=range(n), **s.options)
        wall = time.perf_counter() - t0
        path = path_error(cm, ep, support)
    finally:
        torch.set_num_threads(threads)
    ok = ep.success
    k = int(ok.sum())
    row = {"scenario": s.name, "family": family, "controller": controller_name,
           "model_run": model_run, "n": n, "successes": k, "success_ci": wilson(k, n),
           "median_time_to_target_s": _nanmedian(ep.time_to_target_s[ok]),
           "median_peak_abs_u": _nanmedian(ep.peak_abs_u[ok]),
           "median_effort": _nanmedian(ep.effort[ok]),
           # the batched call's wall time shared among the N episodes it controls
           "ms_per_step": ep.ms_per_step / n}
    err = path["err"]
    extra = {"ms_per_batched_step": ep.ms_per_step, "wall_s": wall, "dt": ep.dt,
             "failures": {str(i): f for i, f in enumerate(ep.failure) if f},
             "median_path_error": _nanmedian(err)}
    if "inside" in path:
        inside = path["inside"]
        valid = np.isfinite(err)
        extra.update(
            outside_fraction=float((valid & ~inside).sum() / max(valid.sum(), 1)),
            median_path_error_inside=_nanmedian(err[valid & inside]),
            median_path_error_outside=_nanmedian(err[valid & ~inside]),
            support_radius=support.radius)
    return Cell(row=row, episodes=ep, path=path, extra=extra, scenario=s)


def _nanmedian(a) -> float | None:
    """The median of the finite entries of ``a``; None where there are none."""
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return None if a.size == 0 else float(np.median(a))


# --- the benchmark ------------------------------------------------------------------------------
def plan(scenarios=None, families=None, controllers=None, store=REFERENCE_STORE, runs=()):
    """The cells to run, as (scenario, family, controller, ModelRun or None), and those that
    cannot run, as dicts with ``why`` ('missing' or 'refused') and ``reason`` (one line each).
    Unknown names raise BenchError."""
    scenarios = list(scenarios or SCENARIOS)
    try:       # any registered family, or 'module:Class', beside the default rows' FAMILIES
        families = [f if f == "truth" else models.resolve(f) for f in families or ()]
    except models.FamilyError as e:
        raise BenchError(str(e)) from None
    for name, known, what in ((scenarios, SCENARIOS, "scenario"), (families, ("truth", *models.names()),
                              "family"), (controllers or (), CONTROLLERS, "controller")):
        bad = [x for x in name if x not in known]
        if bad:
            raise BenchError(f"unknown {what}(s) {', '.join(map(repr, bad))}; known: "
                             f"{', '.join(known)}")
    found = find_models(store, runs)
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
_EPISODE_ARRAYS = ("success", "time_to_target_s", "held_to_end", "peak_abs_u", "effort", "x", "u")


def _digest(job) -> str:
    """What a cell's result depends on besides the code: its scenario, family, controller, n,
    the MPC sizes and the model's bytes."""
    s, fam, c, mr, n, _ = job
    h = hashlib.sha256(json.dumps(
        {"scenario": s.name, "domain": s.domain, "env_task": s.env_task,
         "options": _jsonable(s.options), "law": _jsonable(s.law), "family": fam,
         "controller": c, "n": n, "rule": SUCCESS_RULE, "mpc_dtype": str(MPC_DTYPE),
         "mpc": _mpc_sizes().get(s.domain) if c == "mppi-lqr" else None},
        sort_keys=True).encode())
    if mr is not None:
        f = Path(mr.path) / "model.pt"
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
    arrays["meta"] = np.array(json.dumps(_jsonable(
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
            print(f"  {r['scenario']} / {r['family']} / {r['controller']}: {r['successes']}/"
                  f"{r['n']} ({result.extra['wall_s']:.0f} s, {r['ms_per_step']:.3g} ms per "
                  f"step per episode){note}", flush=True)
        got[i] = result

    for i, j in enumerate(jobs):
        kept = _load_cell(paths[i], j[0]) if paths[i].exists() else None
        if kept is not None:
            finish(i, kept, note=", kept from an interrupted run")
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
    (`symoden_bench.controllers.bench_report`), the cells run by ``workers`` processes (each cell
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
    from symoden_bench.controllers import bench_report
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
        if s.law:
            cell.extra.update(_damping(s.law, mr))
        cells.append(cell)
    if not cells:
        raise BenchError("no cell ran, every one was refused: " + "; ".join(
            f"{c['scenario']}/{c['family']}/{c['controller']}: {c['reason']}" for c in skipped))
    rows = [{k: cell.row[k] for k in ROW_KEYS} for cell in cells]
    results = {"rows": rows}
    details = {
        "success_rule": SUCCESS_RULE, "n": n, "seeds": list(range(n)),
        "scenarios": {s.name: {"domain": s.domain, "env_task": s.env_task,
                               "options": _jsonable(s.options), "law": _jsonable(s.law),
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

    from symoden_bench.controllers import bench_report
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


def _damping(law: dict, mr: ModelRun | None) -> dict:
    """The energy-shaping law's damping, and for a learned model its beta (from the run's
    metrics.json) and what K_d acts as in true units: K_d beta on dq/dt, K_d on p."""
    out = {"K_d": law["K_d"], "damping_on": law.get("damping_on", "v")}
    if mr is not None:
        try:
            beta = json.loads((mr.path / "metrics.json").read_text())["learned"]["beta"]
        except (OSError, ValueError, KeyError):
            return out
        out.update(beta=beta, K_d_in_true_units=law["K_d"] * (beta if out["damping_on"] == "v"
                                                                else 1.0))
    return out


def _mpc_sizes() -> dict:
    from symoden_bench.controllers.mpc import SIZES
    return SIZES


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    return obj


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
