"""Figures (matplotlib, PNG, written atomically): an evaluated run (MSE(t) over the test set,
total energy along a test trajectory against the truth, and, where the model exposes them on a
one-coordinate task, the learned M^-1, V, g against the true functions after the scale beta);
a closed-loop control run (states and controls against time, targets as reference lines)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from symoden_bench._io import atomic_path


def evaluation_figure(m: dict, path, title: str = "") -> Path:
    """Write the figure of metrics ``m`` (as `symoden_bench.metrics.evaluate` returns) to
    ``path`` atomically; returns the path."""
    plt = _pyplot()
    grid = m.get("learned", {}).get("grid")
    ncols = 2 + (3 if grid else 0)
    fig, axes = plt.subplots(1, ncols, figsize=(3.6 * ncols, 3.2), constrained_layout=True)
    t = m["energy_along_test"]["t"]
    ax = axes[0]
    ax.semilogy(t, [max(v, 1e-16) for v in m["mse_t"]], color="C0")
    ax.set(xlabel="t (s)", ylabel="squared error", title="MSE(t), test set")
    ax = axes[1]
    ax.plot(t, m["energy_along_test"]["true"], "k--", label="ground truth")
    ax.plot(t, m["energy_along_test"]["predicted"], color="C1", label="predicted")
    ax.set(xlabel="t (s)", ylabel="total energy (J)", title="energy along a test trajectory (u = 0)")
    ax.legend(frameon=False)
    if grid:
        beta = m["learned"]["beta"]
        for ax, key, label in zip(axes[2:], ("M_inv", "V", "g"),
                                  ("M^-1 / beta", "beta V + c", "beta g")):
            ax.plot(grid["q"], grid[f"{key}_true"], "k--", label="true")
            ax.plot(grid["q"], grid[key], color="C2", label=f"learned ({label})")
            ax.set(xlabel="q (rad)", title=f"{key.replace('_inv', '^-1')}  (beta = {beta:.3g})")
            ax.legend(frameon=False, fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def nearest_turn(q_target, q, angular) -> np.ndarray:
    """q_target with each angle (``angular[i]``) moved by whole turns to lie nearest q."""
    target = np.asarray(q_target, dtype=float).copy()
    for i, is_angle in enumerate(angular):
        if is_angle:
            target[i] += 2 * np.pi * np.round((q[i] - target[i]) / (2 * np.pi))
    return target


def control_figure(run, names, u_names, path, title: str = "", angular=()) -> Path:
    """Time series of each state and control of a closed-loop run (the paper's figures 4, 8, 10),
    the target as black reference lines. ``run``: t (T + 1,), q, v (T + 1, nq), u (T, nu) and q_target (nq,);
    ``angular``: per coordinate, whether it is an angle, whose target line is then drawn at the
    turn (q* + 2 pi k) nearest the run's final value (a link that settles one turn round is
    on target)."""
    plt = _pyplot()

    nq, nu = run.q.shape[1], run.u.shape[1]
    target = nearest_turn(run.q_target, run.q[-1], angular)
    fig, axes = plt.subplots(1, 2 * nq + nu, figsize=(3.0 * (2 * nq + nu), 2.8),
                             constrained_layout=True)
    for i in range(nq):
        axes[i].plot(run.t, run.q[:, i], color="C0")
        axes[i].axhline(target[i], color="k", lw=0.8)
        axes[i].set(xlabel="t (s)", title=names[i])
        axes[nq + i].plot(run.t, run.v[:, i], color="C1")
        axes[nq + i].axhline(0.0, color="k", lw=0.8)
        axes[nq + i].set(xlabel="t (s)", title=f"{names[i]}dot")
    for j in range(nu):
        ax = axes[2 * nq + j]
        ax.step(run.t[:-1], run.u[:, j], where="post", color="C3")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set(xlabel="t (s)", title=u_names[j])
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def task_curves_figure(task_id: str, curves: dict, path) -> Path:
    """The report's per-task figure: MSE(t) over the test set and the total energy along a test
    trajectory, one line per family, ground truth dashed. ``curves``: family -> metrics.json."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.3), constrained_layout=True)
    truth = None
    for k, (family, m) in enumerate(sorted(curves.items())):
        t = m["energy_along_test"]["t"]
        a.semilogy(t, [max(v, 1e-16) for v in m["mse_t"]], color=f"C{k}", label=family)
        b.plot(t, m["energy_along_test"]["predicted"], color=f"C{k}", label=family)
        truth = (t, m["energy_along_test"]["true"])
    if truth is not None:
        b.plot(*truth, "k--", label="ground truth")
    a.set(xlabel="t (s)", ylabel="squared error", title=f"{task_id}: MSE(t), test set")
    b.set(xlabel="t (s)", ylabel="total energy (J)", title="energy along a test trajectory (u = 0)")
    a.legend(frameon=False, fontsize=8)
    b.legend(frameon=False, fontsize=8)
    return _save(fig, path)


def learned_figure(task_id: str, learned: dict, path) -> Path:
    """Learned M^-1, V, g against the truth on a one-coordinate task, after the scale beta."""
    plt = _pyplot()
    grid, beta = learned["grid"], learned["beta"]
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.0), constrained_layout=True)
    for ax, key, label in zip(axes, ("M_inv", "V", "g"), ("M^-1 / beta", "beta V + c", "beta g")):
        ax.plot(grid["q"], grid[f"{key}_true"], "k--", label="true")
        ax.plot(grid["q"], grid[key], color="C2", label=f"learned ({label})")
        ax.set(xlabel="q (rad)", title=key.replace("_inv", "^-1"))
        ax.legend(frameon=False, fontsize=8)
    fig.suptitle(f"{task_id}: SymODEN's learned functions (beta = {beta:.4g})")
    return _save(fig, path)


def sizes_figure(task_id: str, ours: dict, paper: dict | None, path) -> Path:
    """Train and prediction error against the number of training initial conditions (log-log).
    ``ours``: family -> (n_train list, train errors, prediction errors); ``paper``: family ->
    (n_train, train, prediction) of the paper's figure, drawn dashed."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.3), constrained_layout=True)
    for k, family in enumerate(sorted(ours)):
        n, tr, pr = ours[family]
        axes[0].loglog(n, tr, "o-", color=f"C{k}", label=family)
        axes[1].loglog(n, pr, "o-", color=f"C{k}", label=family)
        if paper and family in paper:
            pn, ptr, ppr = paper[family]
            axes[0].loglog(pn, ptr, "--", color=f"C{k}", alpha=0.6)
            axes[1].loglog(pn, ppr, "--", color=f"C{k}", alpha=0.6)
    for ax, what in zip(axes, ("train", "prediction")):
        ax.set(xlabel="training initial conditions", ylabel=f"{what} error",
               title=f"{task_id}: {what} error (paper dashed)")
        ax.legend(frameon=False, fontsize=8)
    return _save(fig, path)


def _save(fig, path) -> Path:
    plt = _pyplot()
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return path


def paper_figure(cells: list[dict], path) -> Path:
    """Ours against the paper's, one point per cell of the appendix table (log-log, one panel per
    split, the diagonal y = x: below it ours is lower). ``cells``: dicts with ``split``,
    ``family``, ``paper_task``, ``mean`` (ours) and ``paper_mean``."""
    plt = _pyplot()
    splits = list(dict.fromkeys(c["split"] for c in cells))
    families = list(dict.fromkeys(c["family"] for c in cells))
    fig, axes = plt.subplots(1, len(splits), figsize=(3.8 * len(splits), 3.6),
                             constrained_layout=True, squeeze=False)
    for ax, split in zip(axes[0], splits):
        mine = [c for c in cells if c["split"] == split]
        both = [v for c in mine for v in (c["mean"], c["paper_mean"])]
        lo, hi = min(both) / 3, max(both) * 3
        ax.loglog([lo, hi], [lo, hi], color="0.6", lw=1, zorder=0)
        for k, family in enumerate(families):
            pts = [c for c in mine if c["family"] == family]
            if not pts:
                continue
            ax.scatter([c["paper_mean"] for c in pts], [c["mean"] for c in pts], s=28,
                       color=f"C{k}", marker="osD^v"[k % 5], label=family)
            for c in pts:
                ax.annotate(str(c["paper_task"]), (c["paper_mean"], c["mean"]), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
        ax.set(xlim=(lo, hi), ylim=(lo, hi), xlabel="the paper's error", ylabel="ours",
               title=f"{split} error (labels: task)")
    axes[0][0].legend(frameon=False, fontsize=8)
    return _save(fig, path)
