"""The control benchmark's cells: every family's learned model drives the true MuJoCo system
through each controller that can use it, the true model's controllers as the ceiling.

    >>> from symoden_bench.closedloop import cells
    >>> cell = cells.run_cell("pendulum-swingup-u2", "truth", "swingup-lqr", n=5)
    >>> cell.row["reached"], cell.row["held"], cell.row["mean_return"]

A (scenario, family, controller) cell runs N seeded initial states in lockstep
(`symoden_bench.closedloop.episode.run_episodes`: one controller call, and for MPC one batched
model rollout, per control step for all N), scored by the one rule of
`symoden_bench.envs.success`. Per cell: the counts reached and held with their 95% Wilson
intervals, the mean return, the medians over the episodes that reached the target of the time
to target, peak |u| and effort (null where none did), the controller's wall time per control
step, and the model's one-step prediction error along the executed path, with where that path
leaves the training data (`path_error`).

Models: the seed-0 run of each (task, family) in a results store (the paper-settings store
``docs/results/paper`` by default), the fully-actuated tasks' in ``docs/results/control-models``
(`FULLY_ACTUATED_MODELS`), or run folders given explicitly; a cell whose model is absent is
reported missing, one whose family lacks what the controller needs is refused (one line, before
any step). A cell as a record of a results store: `symoden_bench.closedloop.cellstore`; the
benchmark in a store: `symoden_bench.closedloop.table`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from symoden_bench import models
from symoden_bench import store as _store
from symoden_bench import tasks as _tasks
from symoden_bench.closedloop import CONTROLLERS
from symoden_bench.closedloop.episode import Episodes, run_episodes
from symoden_bench.closedloop.model import (ControlModel, ModelLacks, TaskMismatch,
                                            capabilities_of)
from symoden_bench.closedloop.mpc import MPPICatch
from symoden_bench.closedloop.scenarios import SCENARIOS, Scenario, expand
from symoden_bench.solvers import rk4_step

N_DEFAULT = 20
"""Initial states per cell (seeds 0 ... N - 1)."""

CELL_THREADS = 1
"""Torch threads a cell runs on, whatever its caller's: comparable step times."""

REFERENCE_STORE = "docs/results/paper"
"""The paper-settings store whose seed-0 runs are the reference models."""

FULLY_ACTUATED_MODELS = "docs/results/control-models"
"""Training run folders (seed 0) of the tasks the paper's table does not train, the
fully-actuated cartpole-fa and acrobot-fa, trained for this benchmark at the budgets that
docs/results/README.md states: found after the store's runs, before any given runs."""

ROW_KEYS = ("scenario", "family", "controller", "model_run", "n", "reached", "reached_ci", "held",
            "held_ci", "mean_return", "median_time_to_target_s", "median_peak_abs_u",
            "median_effort", "ms_per_step")
"""The keys of a row of results.json, in order."""

MPC_DTYPE = torch.float32
"""The MPC rollouts' dtype, for every family (the truth too): float32 costs a learned SymODEN 0.63
of float64's time per control step (17.5 against 27.8 s at 256 samples, 20 states)."""

FAMILIES = ("truth", "naive", "geometric", "unstructured", "symoden", "hnn", "dissipative",
            "lnn", "delan", "sac")
"""The families of the default rows, in the table's order (``truth``: the analytic model;
``dissipative``, ``lnn``, ``delan``: the field's families, issue 24; ``sac``: the model-free
reference, `symoden_bench.closedloop.sac`); ``families=`` takes any registered family or
'module:Class'. HNN has no input for u (``takes_u`` False), so every cell of it is refused
(listed with the reason)."""

SAC_MODELS = "docs/results/sac"
"""SAC folders, one per swing-up scenario (``SAC_MODELS/<scenario>``), trained with
`symoden_bench.closedloop.sac.train`."""

MODEL_FREE = {"sac": "policy"}
"""Model-free families and their one controller (a policy; no model for a law to use), scored on
the scenarios tagged ``swingup``."""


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

    @property
    def file(self) -> Path:
        """The file that holds the model (or policy)."""
        return self.path / ("sac.zip" if self.family == "sac" else "model.pt")

    def load(self):
        if self.family == "sac":
            from symoden_bench.closedloop.sac import Policy
            return Policy(self.path)
        from symoden_bench.train import load_run
        return load_run(self.path).model


def committed(path) -> Path:
    """A folder of the repository's committed results (e.g. REFERENCE_STORE) as given: from the
    working directory where it is there, else from the repository this package runs from (an
    editable install or a checkout), else as given (an installed wheel has none)."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    repo = Path(__file__).resolve().parents[2] / p
    return repo if repo.exists() else p


def find_models(store=REFERENCE_STORE, runs=(), fully_actuated=FULLY_ACTUATED_MODELS,
                sac=SAC_MODELS) -> dict:
    """(task, family) -> ModelRun: the finished seed-0 runs of the results store ``store`` (as
    `symoden_bench.store.read_run` reads them: a damaged or mismatched run is passed over), the
    seed-0 training run folders in ``fully_actuated`` (reference models too), then the training
    run folders ``runs`` (not reference models; they replace the others of the same cell); and
    (scenario, "sac") -> ModelRun: the finished SAC folders in ``sac``."""
    found = {}
    store, fully_actuated, sac = (None if p is None else committed(p)
                                  for p in (store, fully_actuated, sac))
    if sac is not None and Path(sac).is_dir():
        for d in sorted(Path(sac).iterdir()):
            cfg = (_store.read_json(d / "config.json") or {}).get("config") or {}
            if _store.training_status(d) == "finished" and (d / "sac.zip").exists() and \
                    "scenario" in cfg:
                found[(cfg["scenario"], "sac")] = ModelRun(d, "sac", cfg["task"], True)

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


# --- which cells ---------------------------------------------------------------------------------
_SAID: set = set()


def _said(what: str) -> bool:
    """Whether this process has said ``what`` already (and, from now on, that it has)."""
    seen = what in _SAID
    _SAID.add(what)
    return seen


def plan(scenarios=None, families=None, controllers=None, store=REFERENCE_STORE, runs=(), *,
         fully_actuated=FULLY_ACTUATED_MODELS, sac=SAC_MODELS, default_controller=False,
         chosen=None):
    """The cells to run, as (scenario, family, controller, ModelRun or None), and those that
    cannot run, as dicts with ``why`` ('missing' or 'refused') and ``reason`` (one line each);
    the models from `find_models`. ``scenarios``: names or tags (default: every scenario).
    Without ``controllers``, each scenario's (its default only, with ``default_controller``;
    for (scenario, family, model run or None) in ``chosen``, that one controller). Unknown
    names raise BenchError."""
    scenarios = expand(scenarios)
    chosen = {} if controllers else (chosen or {})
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
    found = find_models(store, runs, fully_actuated, sac)
    if store == REFERENCE_STORE and not (committed(store) / "runs").is_dir() and \
            not _said("no reference store"):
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
        ctrls = [c for c in (controllers or s.controllers[:1 if default_controller else None])
                 if c in s.controllers]
        for fam in fams:
            if fam in MODEL_FREE:
                _model_free(s, fam, controllers, found, todo, skipped)
                continue
            if fam != "truth" and not models.get(fam).takes_u:
                skipped.append({"scenario": sname, "family": fam, "controller": "-",
                                "why": "refused", "reason": f"the {fam} family has no input "
                                f"for u, so no controller can act through it"})
                continue
            mr = None if fam == "truth" else found.get((s.model_task, fam))
            best = chosen.get((sname, fam, None if mr is None else mr.path.name))
            for c in ([best] if best else ctrls):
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
    """The cell of a model-free family on scenario ``s``: its policy, on a swing-up (or a
    robustness scenario of one: the nominal swing-up's policy) only."""
    c = MODEL_FREE[fam]
    if controllers and c not in controllers:
        return
    base = s.nominal or s.name
    if "swingup" not in SCENARIOS[base].tags:
        skipped.append({"scenario": s.name, "family": fam, "controller": c, "why": "refused",
                        "reason": f"a {fam} policy is trained on the swing-up scenarios only"})
        return
    mr = found.get((base, fam))
    if mr is None:
        skipped.append({"scenario": s.name, "family": fam, "controller": c, "why": "missing",
                        "reason": f"no finished {fam} policy of scenario {base} in "
                                  f"{SAC_MODELS} (train one: symoden-bench sac --scenario "
                                  f"{base} --out {SAC_MODELS}/{base})"})
    else:
        todo.append((s, fam, c, mr))


def control_model(scenario: Scenario, family: str, model=None) -> ControlModel:
    """The ControlModel of a cell: the truth, or ``model`` (a trained family of the scenario's
    task; TaskMismatch, one line, for a model of another task)."""
    if family == "truth":
        return ControlModel.truth(scenario.domain)
    if family in MODEL_FREE:
        return None
    return ControlModel.learned(model, scenario.domain)


def controller(scenario: Scenario, name: str, cm: ControlModel):
    """The controller ``name`` of ``scenario`` from ``cm``; ModelLacks (one line) before any
    step where the model lacks what it needs."""
    if cm is None:
        raise BenchError(f"a model-free policy is its own controller ({name!r} needs a model)")
    if name not in scenario.controllers:
        raise BenchError(f"controller {name!r} is not one of scenario {scenario.name}'s: "
                         f"{', '.join(scenario.controllers)}")
    u_max = scenario.options.get("u_max", _env_u_max(scenario))
    if name == "energy-shaping":
        return CONTROLLERS[name](cm, u_max, **scenario.law)
    if name == "mppi-lqr":
        return MPPICatch(cm, u_max=u_max, dtype=MPC_DTYPE)
    return CONTROLLERS[name](cm, u_max=u_max)


def _env_u_max(scenario: Scenario):
    from symoden_bench import envs
    return envs.load(scenario.domain, scenario.env_task).task.u_max


# --- the model along the executed path ------------------------------------------------------------
class TrainingSupport:
    """Where the training data (of ``n_train`` initial conditions, ``data_seed``) are: the distance of a point (x, u) to the nearest training point,
    each coordinate scaled by the training points' standard deviation; a point is ``inside`` when
    that distance is at most ``radius``, the 99th percentile of the test points' distances (the
    test set is drawn like the training set, so 1% of in-distribution points fall outside)."""

    def __init__(self, task_name: str, n_train: int = 64, data_seed: int = 0):
        from symoden_bench import data
        ds = data.load(_tasks.get(task_name), n_train, data_seed)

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
                     bool(self.episodes.reached[0]), self.path["err"][0],
                     None if distance is None else distance[0], self.extra.get("support_radius"))


@dataclass
class Trace:
    """Initial state 0 of a cell of a scenario on an environment of ``domain``, as its figure and
    video tile show it: the recorded observations x (T + 1, obs_dim) at dt (s), whether it
    succeeded, the model's one-step path error err (T,) and the path's distance (T,) to the
    training data, whose edge is at support_radius (both None without a support); ``reached``:
    whether that episode reached the target. Read from a cell's record
    (`symoden_bench.closedloop.cellstore.trace`)."""

    scenario: str
    domain: str
    family: str
    controller: str
    dt: float
    x: np.ndarray
    reached: bool
    err: np.ndarray
    distance: np.ndarray | None = None
    support_radius: float | None = None

    @property
    def key(self) -> tuple:
        return self.scenario, self.family, self.controller


class _Unbuilt:
    """A controller that could not be built: every call raises why, failing its episodes."""

    def __init__(self, why: str):
        self.why = why

    def __call__(self, x):
        raise RuntimeError(self.why)


def run_cell(scenario: Scenario | str, family: str, controller_name: str, model=None, *,
             n: int = N_DEFAULT, model_run: str | None = None,
             support: TrainingSupport | None = None) -> Cell:
    """Run one cell over seeds 0 ... n - 1. Refusals (TaskMismatch, ModelLacks, BenchError) are
    raised before any step. A controller that this model cannot give (an LQR without a finite
    solution, a singular linearisation) fails every episode of the cell with that reason."""
    s = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise BenchError(f"n must be an integer >= 1, got {n!r}")
    threads = torch.get_num_threads()
    torch.set_num_threads(CELL_THREADS)
    try:
        cm = control_model(s, family, model)
        try:
            ctrl = model if family in MODEL_FREE else controller(s, controller_name, cm)
        except (ModelLacks, TaskMismatch, BenchError):
            raise
        except (ValueError, ArithmeticError) as e:
            ctrl = _Unbuilt(f"{controller_name} cannot be built from this model: "
                            f"{type(e).__name__}: {e}")
        t0 = time.perf_counter()
        ep = run_episodes(ctrl, s.domain, s.env_task, seeds=range(n), **s.options)
        wall = time.perf_counter() - t0
        # a policy has no model to predict with: its path error is not defined
        path = ({"err": np.full(ep.u.shape[:2], np.nan)} if cm is None
                else path_error(cm, ep, support))
    finally:
        torch.set_num_threads(threads)
    ok = ep.reached
    k, h = int(ok.sum()), int(ep.held.sum())
    row = {"scenario": s.name, "family": family, "controller": controller_name,
           "model_run": model_run, "n": n, "reached": k, "reached_ci": wilson(k, n), "held": h,
           "held_ci": wilson(h, n), "mean_return": float(ep.returns.mean()),
           "median_time_to_target_s": _nanmedian(ep.time_to_target_s[ok]),
           "median_peak_abs_u": _nanmedian(ep.peak_abs_u[ok]),
           "median_effort": _nanmedian(ep.effort[ok]),
           # the batched call's wall time shared among the N episodes it controls
           "ms_per_step": ep.ms_per_step / n}
    err = path["err"]
    extra = {"ms_per_batched_step": ep.ms_per_step, "wall_s": wall, "dt": ep.dt,
             "failures": {str(i): f for i, f in enumerate(ep.failure) if f},
             "clipped_fraction": float(ep.clipped_fraction.mean()),
             "energy_unit": cm.unit if cm is not None and "energy" in cm.capabilities else None,
             "median_path_error": _nanmedian(err)}
    if family in MODEL_FREE:     # what it trained on, against a learned model's 6,080 transitions
        extra["env_steps"] = model.config["steps"]
    if "inside" in path:
        inside = path["inside"]
        valid = np.isfinite(err)
        extra.update(
            outside_fraction=float((valid & ~inside).sum() / max(valid.sum(), 1)),
            median_path_error_inside=_nanmedian(err[valid & inside]),
            median_path_error_outside=_nanmedian(err[valid & ~inside]),
            support_radius=support.radius)
    return Cell(row=row, episodes=ep, path=path, extra=extra, scenario=s)


def jsonable(obj):
    """``obj`` with numpy arrays and numbers as lists and floats (non-finite: None), for JSON."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def _nanmedian(a) -> float | None:
    """The median of the finite entries of ``a``; None where there are none."""
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return None if a.size == 0 else float(np.median(a))
