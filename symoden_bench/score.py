"""Scoring on the frozen, versioned datasets: a trained run of ours, any torch model ``f(x, u)``,
or a file of predicted trajectories. Each gives the same scores as our families (the metrics of
`symoden_bench.metrics`) and can go into a results store beside them.

    >>> from symoden_bench import score
    >>> m = score.score_model(my_field, "pendulum-embed")        # my_field(x, u) -> dx/dt
    >>> m = score.score_predictions("preds.npz", "pendulum-embed")

Predictions file (``.npz``): arrays ``train``, ``test`` and ``prediction``, each the predicted
observations of that split's trajectories, shaped (and ordered) exactly as the dataset's
``ds.<split>.x``: (controls x initial conditions, points, obs), rows control-major, starting from
the true first state. Write one with `write_predictions`; `template` gives the shapes, the
initial states and the controls to predict from.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from symoden_bench import data, metrics, tasks


__all__ = ["score_model", "score_predictions", "score_run", "template", "write_predictions",
           "read_predictions", "load_field", "describe", "check_finite"]


class _Field(torch.nn.Module):
    """A plain callable f(x, u) -> dx/dt as a module (integrated in float64)."""

    def __init__(self, f):
        super().__init__()
        self.f = f

    def forward(self, x, u):
        return self.f(x, u)


def score_model(f, task, n_train: int = 64, data_seed: int = 0, solver: str = "rk4") -> dict:
    """Every metric of a vector field ``f(x, u) -> dx/dt`` (a torch module, or any callable on
    float64 tensors x (B, obs), u (B, nu)) on the task's dataset, integrated with ``solver``."""
    task = tasks.get(task)
    model = f if isinstance(f, torch.nn.Module) else _Field(f)
    ds = data.load(task, n_train, data_seed)
    hook = model.register_forward_hook(_dx_dt_shape)
    try:
        return metrics.evaluate(model, ds, solver=solver)
    finally:
        hook.remove()


def _dx_dt_shape(module, inputs, output) -> None:
    """A field's output must be dx/dt, shaped as x: (B, 1) where (B, 2) is due would broadcast."""
    x = inputs[0]
    shape = tuple(output.shape) if isinstance(output, torch.Tensor) else type(output).__name__
    if shape != tuple(x.shape):
        raise ValueError(f"the vector field returned {shape} for x of shape {tuple(x.shape)}: "
                         f"f(x, u) must return dx/dt, shaped as x")


def check_finite(m: dict, what: str) -> dict:
    """``m`` (scores), checked to hold only finite numbers: raises `metrics.NonFinite` naming
    the first key that is NaN or infinite (strict JSON has neither, and a mean of inf is no
    score)."""
    def walk(node, key):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, f"{key}.{k}" if key else str(k))
        elif isinstance(node, (list, tuple)):
            for i, v in enumerate(node):
                walk(v, f"{key}[{i}]")
        elif isinstance(node, float) and not np.isfinite(node):
            raise metrics.NonFinite(f"{what}: score {key} is {node}; scores must be finite "
                                    f"(the predictions blow up or overflow)")
    walk(m, "")
    return m


def template(task, n_train: int = 64, data_seed: int = 0) -> dict:
    """What a predictor needs: per split, the shape of the expected array, the true first states
    x0 (B, obs) and the controls u (B, nu); and dt."""
    task = tasks.get(task)
    ds = data.load(task, n_train, data_seed)
    return {"task": ds.name, "dt": task.dt,
            **{name: {"shape": s.x.shape, "x0": s.x[:, 0], "u": s.u}
               for name, s in ds.splits().items()}}


def write_predictions(path, preds: dict) -> Path:
    """Save ``preds`` (split name -> array) in the predictions format."""
    path = Path(path)
    np.savez_compressed(path, **{k: np.asarray(preds[k], dtype=np.float64)
                                 for k in data.SPLITS})
    return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")


def read_predictions(path, shapes: dict | None = None) -> dict:
    """The arrays of a predictions file, checked for the three splits; with ``shapes`` (split ->
    the shape it must have), each array's shape and dtype (real floating point) are checked in
    the archive's headers, before any array is read."""
    import zipfile

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            headers = {name[:-4]: _npy_header(z, name) for name in z.namelist()
                       if name.endswith(".npy")}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a readable .npz predictions file ({e})") from None
    missing = [k for k in data.SPLITS if k not in headers]
    if missing:
        raise ValueError(f"{path}: missing array(s) {', '.join(missing)}; a predictions "
                         f"file holds {', '.join(data.SPLITS)}")
    for k in data.SPLITS:
        shape, dtype = headers[k]
        _check_dtype(f"{path}: {k}", dtype)
        if shapes is not None and tuple(shape) != tuple(shapes[k]):
            raise ValueError(f"{path}: predictions of the {k} split must have shape "
                             f"{tuple(shapes[k])}, got {tuple(shape)}")
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in data.SPLITS}


def _npy_header(z, name: str):
    """(shape, dtype) of the .npy member ``name`` of the zip ``z``, from its header alone."""
    from numpy.lib import format as npy
    with z.open(name) as fh:
        version = npy.read_magic(fh)
        read = {(1, 0): npy.read_array_header_1_0, (2, 0): npy.read_array_header_2_0}.get(version)
        if read is None:
            raise ValueError(f"{name}: .npy format version {version} is not read here")
        shape, _, dtype = read(fh)
    return shape, dtype


def _check_dtype(what: str, dtype) -> None:
    """Refuse all but real floating point (bool, integers, complex, strings, objects)."""
    dtype = np.dtype(dtype)
    if dtype.kind != "f":
        raise ValueError(f"{what}: predictions must be real floating point, got dtype {dtype}")


def score_predictions(preds, task, n_train: int = 64, data_seed: int = 0) -> dict:
    """The scores of predicted trajectories (a dict of arrays or a predictions file): errors of
    the three splits, MSE(t), energy along a test trajectory, energy drift. (The off-distribution
    scores need a model to integrate: `score_model`.)"""
    task = tasks.get(task)
    ds = data.load(task, n_train, data_seed)
    shapes = {name: split.x.shape for name, split in ds.splits().items()}
    if not isinstance(preds, dict):
        preds = read_predictions(preds, shapes)
    for name in data.SPLITS:
        if name not in preds:
            raise ValueError(f"predictions of the {name} split are missing")
        _check_dtype(f"the {name} split", np.asarray(preds[name]).dtype)
    return {"dataset": ds.provenance(), **metrics.prediction_scores(ds, preds)}


def describe(m: dict) -> str:
    """The scores ``m`` as lines of text: the run (for a run of ours), each split's mean and std,
    the energy drift and, where the model has them, the learned M^-1, V, g against the truth."""
    lines = []
    if "run" in m:
        r = m["run"]
        lines.append(f"{r['model']} on {m['dataset']['dataset']}: {r['n_params']} parameters, "
                     f"{r['epochs']} epochs = {r['updates']} updates (batch: {r['batch']}), "
                     f"trained in {r['train_wall_s']:.0f} s")
    lines.append(f"  {'split':<22} {'mean':>12} {'std':>12}   (per-trajectory squared error)")
    rows = [(s, m[s]) for s in data.SPLITS]
    if "prediction_unseen" in m:
        rows.append(("prediction, unseen ICs", m["prediction_unseen"]))
    rows += [(f"controls: {k}", v) for k, v in m.get("controls_unseen", {}).items()]
    lines += [f"  {name:<22} {v['mean']:>12.4g} {v['std']:>12.4g}" for name, v in rows]
    d = m["energy_drift_unforced"]
    lines.append(f"  energy drift of unforced predictions: mean {d['mean']:.3g} J, max "
                 f"{d['max']:.3g} J (ground truth {d['ground_truth_max']:.1e} J)")
    if "energy_error_unforced" in m:
        e = m["energy_error_unforced"]
        lines.append(f"  energy error of unforced predictions against the truth's: mean "
                     f"{e['mean']:.3g} J, max {e['max']:.3g} J")
    if "learned" in m:
        L = m["learned"]
        lines.append(f"  learned vs true (after beta = {L['beta']:.4g}): relative error M^-1 "
                     f"{L['M_inv_rel_error']:.3g}, V {L['V_rel_error']:.3g}, g "
                     f"{L['g_rel_error']:.3g}")
    return "\n".join(lines)


def load_field(spec: str):
    """The vector field named by ``--field MODULE:ATTR``: the module is imported from the current
    folder too (a console script does not put it on sys.path); a class, or a function named
    ``make``, is called to build it."""
    import importlib
    import os
    import sys

    mod, _, attr = spec.partition(":")
    if not mod or not attr:
        raise ValueError(f"--field must be MODULE:ATTRIBUTE, got {spec!r}")
    added = os.getcwd() not in sys.path and "" not in sys.path
    if added:
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(mod)
    except ImportError as e:
        raise ValueError(f"--field {spec}: cannot import module {mod!r} ({e})") from None
    finally:
        if added:
            sys.path.remove(os.getcwd())
    try:
        f = getattr(module, attr)
    except AttributeError:
        raise ValueError(f"--field {spec}: module {mod!r} ({module.__file__}) has no attribute "
                         f"{attr!r}") from None
    if isinstance(f, type) or (callable(f) and getattr(f, "__name__", "") == "make"):
        f = f()
    if not callable(f):
        raise ValueError(f"--field {spec}: {attr} is a {type(f).__name__}, not a callable "
                         f"f(x, u)")
    return f


def score_run(path, solver: str | None = None, figure: bool = True,
              beside: bool = False) -> dict:
    """Evaluate a run folder of ours (written by `symoden_bench.train.train`): metrics.json, and
    evaluation.png beside it; ``beside``: the run's record stays as it is, and the evaluation is
    written as metrics-SOLVER.json and evaluation-SOLVER.png."""
    from symoden_bench._io import write_json
    from symoden_bench.train import load_run

    run = load_run(path)
    c = run.config
    ds = data.load(c.task, c.n_train, c.data_seed)
    t0 = time.perf_counter()
    m = metrics.evaluate(run.model, ds, solver=solver or c.solver)
    m["run"] = {"model": c.model, "task": c.task, "n_params": run.model.n_params,
                "epochs": c.epochs, "updates": c.updates, "batch": c.batch,
                "train_wall_s": run.history["wall_s"][-1],
                "evaluate_wall_s": time.perf_counter() - t0}
    stem = f"-{solver or c.solver}" if beside else ""
    m["run"]["files"] = [f"metrics{stem}.json", f"evaluation{stem}.png"]
    write_json(run.path / f"metrics{stem}.json", m)
    if figure:
        from symoden_bench.plots import evaluation_figure
        evaluation_figure(m, run.path / f"evaluation{stem}.png", f"{c.model} on {ds.name}")
    return m
