"""Evaluation: the paper's per-trajectory errors, energy along predictions, learned M^-1, V, g
against the truth (after fitting the unobservable scale beta), and errors off the training
distribution (unseen initial conditions, unseen controls).

Errors (the paper's, docs/paper.md): integrate the model from the first state of each trajectory
over all its points; sum the squared error over the points (t0 included) and the observation's
dimensions; report the mean and std over the trajectories.
"""

from __future__ import annotations

import numpy as np
import torch

from symoden_bench.data import Dataset, Split
from symoden_bench.models.base import Geometry
from symoden_bench.solvers import odeint

class NonFinite(ValueError):
    """A prediction or a score that came out NaN or infinite (a model that blew up, or errors that
    overflow float64)."""


UNSEEN_CONSTANTS = (3.0, 4.0, 5.0)
"""|u| of the constant controls beyond the training range (|u| <= 2) that `evaluate` scores."""


def _dtype_device(model):
    """The model's floating dtype and device (float64 on the CPU for a parameter-free model, such
    as the true physics plugged into SymODEN)."""
    p = next((t for t in model.parameters() if t.is_floating_point()), None)
    return (p.dtype, p.device) if p is not None else (torch.float64, torch.device("cpu"))


def rollout(model, x0, u, steps: int, dt: float, solver: str = "rk4") -> np.ndarray:
    """Predicted observations (B, steps + 1, obs) from x0 (B, obs); u (B, nu) held, or
    (B, steps, nu) piecewise constant (zero-order hold at dt). float64 numpy out."""
    dtype, device = _dtype_device(model)
    x = torch.as_tensor(np.asarray(x0), dtype=dtype, device=device)
    u = torch.as_tensor(np.asarray(u), dtype=dtype, device=device)
    with torch.no_grad():
        if u.ndim == 2:
            t = torch.arange(steps + 1, dtype=dtype, device=device) * dt
            xs = odeint(lambda t, x: model(x, u), x, t, method=solver).transpose(0, 1)
        else:
            out, t = [x], torch.tensor([0.0, dt], dtype=dtype, device=device)
            for k in range(steps):
                uk = u[:, k]
                x = odeint(lambda t, x: model(x, uk), x, t, method=solver)[-1]
                out.append(x)
            xs = torch.stack(out, dim=1)
    return xs.double().cpu().numpy()


def predicted_q(model, task, q0, v0, u, steps: int) -> np.ndarray:
    """The configurations (steps + 1, nq) a model predicts, open loop, from one state q0, v0
    (nq,) under u: (nu,) held or (steps, nu) piecewise constant (e.g. a ghost in a video)."""
    x0 = task.observe(np.asarray(q0)[None], np.asarray(v0)[None])
    pred = rollout(model, x0, np.asarray(u)[None], steps, task.dt)
    return task.unobserve(pred[0])[0]


def trajectory_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-trajectory error: squared error summed over points and dimensions, (B,)."""
    return ((pred - true) ** 2).sum(axis=(1, 2))


def _stats(errors: np.ndarray) -> dict:
    return {"mean": float(np.mean(errors)), "std": float(np.std(errors)), "n": int(len(errors))}


def split_error(model, split: Split, dt: float, solver: str = "rk4"):
    """(stats, predictions) of one split."""
    pred = rollout(model, split.x[:, 0], split.u, split.x.shape[1] - 1, dt, solver)
    return _stats(trajectory_errors(pred, split.x)), pred


def sum_of_sines(rng: np.random.Generator, B: int, steps: int, nu: int, dt: float) -> np.ndarray:
    """A time-varying control within +-2 that training never saw: per trajectory and actuator
    1.2 sin(2 pi 0.4 t + a) + 0.8 sin(2 pi 1.1 t + b), random phases; (B, steps, nu)."""
    t = dt * np.arange(steps)[None, :, None]
    a, b = rng.uniform(0, 2 * np.pi, (2, B, 1, nu))
    return 1.2 * np.sin(2 * np.pi * 0.4 * t + a) + 0.8 * np.sin(2 * np.pi * 1.1 * t + b)


def _truth(task, q0, v0, u, steps):
    q, v = task.sys.simulate(q0, v0, u, steps, task.dt)
    return task.observe(q, v)


def learned_functions(model, task, n: int = 1024) -> dict:
    """M^-1, V, g of a model that exposes them, against the truth on positions from the task's
    range (a grid of 101 angles for one coordinate). With velocity data H is learned only up to
    a scale: M^-1_learned = beta M^-1, g_learned = g / beta, V_learned = V / beta + c; beta is fitted
    by least squares on M^-1, c on V, and the errors are relative, after those fits."""
    G = Geometry.of(task)
    lo, hi = np.array(task.q_range).T
    if task.nq == 1:
        q = np.linspace(max(lo[0], -np.pi), min(hi[0], np.pi), 101)[:, None]
    else:
        q = lo + (hi - lo) * np.random.default_rng(0).random((n, task.nq))
    x = task.observe(q, np.zeros_like(q))
    dtype, device = _dtype_device(model)
    y = torch.as_tensor(x[:, :G.dy], dtype=dtype, device=device)
    with torch.no_grad():
        M_e = model.M_inv_net(y).double().cpu().numpy()
        V_e = model.potential(y).double().cpu().numpy()
        g_e = model.input_matrix(y).double().cpu().numpy()
    s = task.sys
    M_t, V_t, g_t = s.inverse_mass_matrix(q), s.potential(q), s.input_matrix(q)
    beta = float((M_e * M_t).sum() / (M_t * M_t).sum())
    c = float(np.mean(V_t - beta * V_e))
    out = {
        "beta": beta,
        "M_inv_rel_error": float(np.linalg.norm(M_e / beta - M_t) / np.linalg.norm(M_t)),
        "V_rel_error": float(np.linalg.norm(beta * V_e + c - V_t) / np.linalg.norm(V_t - V_t.mean())),
        "g_rel_error": float(np.linalg.norm(beta * g_e - g_t) / np.linalg.norm(g_t)),
    }
    if task.nq == 1:      # curves for plots: q, learned (rescaled) and true
        out["grid"] = {"q": q[:, 0].tolist(),
                       "M_inv": (M_e[:, 0, 0] / beta).tolist(), "M_inv_true": M_t[:, 0, 0].tolist(),
                       "V": (beta * V_e + c).tolist(), "V_true": V_t.tolist(),
                       "g": (beta * g_e[:, 0, 0]).tolist(), "g_true": g_t[:, 0, 0].tolist()}
    return out


def prediction_scores(ds: Dataset, preds: dict) -> dict:
    """The scores that need only predicted trajectories of the three splits (``preds[name]``
    shaped as ``ds.<name>.x``): per-trajectory errors, MSE(t) and the analytic energy along a test
    trajectory, the energy drift of the unforced predictions."""
    task = ds.task
    out = {}
    for name, split in ds.splits().items():
        pred = np.asarray(preds[name], dtype=np.float64)
        if pred.shape != split.x.shape:
            raise ValueError(f"predictions of the {name} split must have shape "
                             f"{split.x.shape}, got {pred.shape}")
        if not np.all(np.isfinite(pred)):
            raise NonFinite(f"predictions of the {name} split are not all finite")
        with np.errstate(over="ignore", invalid="ignore"):
            out[name] = _stats(trajectory_errors(pred, split.x))
        if not (np.isfinite(out[name]["mean"]) and np.isfinite(out[name]["std"])):
            raise NonFinite(f"the {name} split's error is {out[name]['mean']}: its predictions "
                            f"reach |x| = {np.abs(pred).max():.3g}, whose squared error "
                            f"overflows float64")
    test = ds.test
    out["mse_t"] = ((preds["test"] - test.x) ** 2).sum(-1).mean(0).tolist()
    k = task.zero_control * test.n_ic                   # first test trajectory with u = 0
    out["energy_along_test"] = {"t": test.t.tolist(), "true": task.energy(test.x[k]).tolist(),
                                "predicted": task.energy(preds["test"][k]).tolist()}
    E = task.energy(preds["prediction"])
    E_true = task.energy(ds.prediction.x)
    out["energy_drift_unforced"] = {
        "mean": float(np.abs(E - E[:, :1]).max(1).mean()),
        "max": float(np.abs(E - E[:, :1]).max()),
        "ground_truth_max": float(np.abs(E_true - E_true[:, :1]).max())}
    # against the truth's own energy along the same trajectory: for a damped system the truth
    # loses energy, and a drift from E(0) would count that loss as the model's error
    gap = np.abs(E - E_true).max(1)
    out["energy_error_unforced"] = {"mean": float(gap.mean()), "max": float(gap.max())}
    return out


def evaluate(model, ds: Dataset, solver: str = "rk4", seed: int = 0) -> dict:
    """Every metric of one trained model on its dataset (JSON-able)."""
    task = ds.task
    model.eval()
    out = {"dataset": ds.provenance(), "solver": solver}
    preds = {name: split_error(model, split, task.dt, solver)[1]
             for name, split in ds.splits().items()}
    out.update(prediction_scores(ds, preds))
    test = ds.test

    # off the training distribution, from the test initial conditions
    q0, v0 = test.q[:test.n_ic, 0], test.v[:test.n_ic, 0]
    B, steps = len(q0), task.prediction_points - 1
    u0 = np.zeros((B, task.nu))
    x_true = _truth(task, q0, v0, u0, steps)
    out["prediction_unseen"] = _stats(trajectory_errors(
        rollout(model, x_true[:, 0], u0, steps, task.dt, solver), x_true))
    steps = task.points - 1
    u = sum_of_sines(np.random.default_rng(seed), B, steps, task.nu, task.dt)
    x_true = _truth(task, q0, v0, u, steps)
    unseen = {"sines": _stats(trajectory_errors(
        rollout(model, x_true[:, 0], u, steps, task.dt, solver), x_true))}
    for mag in UNSEEN_CONSTANTS:
        errs = []
        for sign in (1.0, -1.0):
            for j in range(task.nu):
                uc = np.zeros((B, task.nu))
                uc[:, j] = sign * mag
                x_true = _truth(task, q0, v0, uc, steps)
                errs.append(trajectory_errors(
                    rollout(model, x_true[:, 0], uc, steps, task.dt, solver), x_true))
        unseen[f"constant_{mag:g}"] = _stats(np.concatenate(errs))
    out["controls_unseen"] = unseen
    if {"M_inv", "V", "g"} <= getattr(type(model), "exposes", frozenset()):
        out["learned"] = learned_functions(model, task)
    return out
