"""The control benchmark's part of a store's report (`sections`, used by
`symoden_bench.report`): the table of the store's cells, what did not run and why,
``control-success.png`` (held and reached with 95% Wilson intervals), ``path-SCENARIO.png`` (the
model's one-step prediction error along the executed path of initial state 0, and that path's
distance to the training data) and ``video-SCENARIO.mp4`` (initial state 0, every cell's attempt
side by side, one tile each)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from symoden_bench._io import atomic_path

TILE = (240, 192)
"""Width, height of a video tile, pixels (multiples of 8, the mp4 encoder's block)."""
LABEL_H = 16
"""Height of a tile's label strip, pixels (the picture below it is TILE's height less this)."""
COLUMNS = 4
"""Tiles per row of the video grid."""
MAX_FPS = 25.0
"""Frames per second at most (every k-th control step at dt < 1 / MAX_FPS)."""


def _fmt(x, spec=".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else \
        format(x, spec)


HEADERS = ("scenario", "family", "controller", "reached", "held", "held 95% CI", "mean return",
           "time to target (s)", "peak |u|", "effort", "ms per step",
           "path error in / out of data", "steps out of data", "commit")
"""The columns of the control table."""


def table_rows(cells) -> list[list[str]]:
    """The control table's rows (HEADERS) of ``cells`` (`cellstore.collect`'s finished items)."""
    out = []
    for c in cells:
        r, e = c["row"], c["extra"]
        commit = ((c.get("provenance") or {}).get("code") or {}).get("git_commit") or "-"
        out.append([
            r["scenario"], r["family"], r["controller"], f"{r['reached']}/{r['n']}",
            f"{r['held']}/{r['n']}", f"{r['held_ci'][0]:.2f}-{r['held_ci'][1]:.2f}",
            _fmt(r["mean_return"], ".1f"), _fmt(r["median_time_to_target_s"]),
            _fmt(r["median_peak_abs_u"]), _fmt(r["median_effort"]), _fmt(r["ms_per_step"]),
            f"{_fmt(e.get('median_path_error_inside'), '.2g')} / "
            f"{_fmt(e.get('median_path_error_outside'), '.2g')}",
            f"{_fmt(100 * e['outside_fraction'], '.0f')}%" if "outside_fraction" in e else "-",
            commit[:10]])
    return out


def order(key) -> tuple:
    """The sort key of a cell's (scenario, family, controller) in the table: scenarios, families
    and controllers in their registries' order, unknown names after, by name."""
    from symoden_bench.closedloop import CONTROLLER_NAMES
    from symoden_bench.closedloop.cells import FAMILIES
    from symoden_bench.closedloop.scenarios import SCENARIOS
    rank = {k: i for i, k in enumerate([*SCENARIOS, *FAMILIES, *CONTROLLER_NAMES])}
    return tuple((rank.get(k, len(rank)), str(k)) for k in key)


def is_nominal(cell) -> bool:
    """Whether ``cell`` (`cellstore.collect`'s item) is of a nominal scenario, not a robustness
    variant of one (a scenario unknown to the registry counts as nominal)."""
    from symoden_bench.closedloop.scenarios import SCENARIOS
    s = SCENARIOS.get(cell["key"][0])
    return s is None or s.nominal is None


def best_cells(cells, rank=lambda r: (r["held"], r["reached"])) -> dict:
    """{(family, scenario): the rows of ``cells`` (`cellstore.collect`'s current items) that
    rank first there by ``rank(row)``, ties in `order`}."""
    best = {}
    for c in sorted(cells, key=lambda c: order(c["key"])):
        r = c["row"]
        key, score = (r["family"], r["scenario"]), rank(r)
        if key not in best or score > best[key][0]:
            best[key] = (score, [r])
        elif score == best[key][0]:
            best[key][1].append(r)
    return {k: rows for k, (_, rows) in best.items()}


def best_table(cells) -> tuple[list[str], list[list[str]]]:
    """(headers, rows) of ``cells`` (`cellstore.collect`'s current items): a row per family, a
    column per scenario, each entry the held count of the family's best controller there (most
    held, then most reached) and that controller (shaping: energy shaping, pump: energy swing-up
    + LQR, MPPI: MPPI + LQR; controllers that tie, each); '-' where no cell ran."""
    short = {"energy-shaping": "shaping", "swingup-lqr": "pump", "mppi-lqr": "MPPI"}
    best = best_cells(cells)
    scenarios = sorted({k[1] for k in best}, key=lambda s: order((s,)))
    families = sorted({k[0] for k in best}, key=lambda f: order((f,)))
    rows = []
    for f in families:
        rows.append([f] + ["-" if (f, s) not in best else
                           "{held}/{n} ".format(**best[f, s][0]) +
                           ", ".join(short.get(r["controller"], r["controller"])
                                     for r in best[f, s])
                           for s in scenarios])
    return ["family", *(f"`{s}`" for s in scenarios)], rows


def headline_table(store, robustness: bool = False) -> str:
    """The Markdown of `best_table` over the current cells of ``store``'s nominal scenarios (the
    control table of the README, the docs' home page and docs/control.md), or with
    ``robustness`` over its robustness variants (docs/control.md's robustness table)."""
    from symoden_bench import markup
    from symoden_bench.closedloop import cellstore
    return markup.table_md(*best_table([c for c in cellstore.collect(store)
                                        if c["current"] and is_nominal(c) != robustness]))


def timing(store, cells) -> str:
    """One sentence on when and where ``cells`` ran: the span from the first one's start to the
    last one's end, the cells' own time, the processors, and the control sweeps' wall times."""
    import time as _time

    from symoden_bench import store as _store
    t0, t1 = min(c["started"] for c in cells), max(c["finished_at"] for c in cells)
    cpus = sorted({((c["provenance"] or {}).get("machine") or {}).get("cpu", "?") for c in cells})
    sweeps = [sw for sw in _store.info(store).get("sweeps", [])
              if sw.get("preset") == _store.CONTROL_BENCH and "wall_s" in sw]
    day = _time.strftime("%Y-%m-%d %H:%M", _time.gmtime(t0))
    text = (f"The {len(cells)} cells ran from {day} UTC for {t1 - t0:,.0f} s (first start to "
            f"last end), {sum(c['wall_s'] for c in cells):,.0f} s of cell time, on "
            f"{', '.join(cpus)}")
    if sweeps:
        walls = " + ".join(f"{sw['wall_s']:,.0f}" for sw in sweeps)
        text += f"; the control-bench calls' phases took {walls} s (store.json)"
    return text + "."


def not_run(store, keys) -> list[dict]:
    """The cells the store's control sweeps could not run (missing model, refused), once each
    (a refusal over a missing model), leaving out those with a finished cell (``keys``)."""
    from symoden_bench import store as _store
    kept = {}
    for sw in _store.info(store).get("sweeps", []):
        for c in sw.get("not_run", []):
            key = (c.get("scenario"), c.get("family"), c.get("controller"))
            if key not in keys and (key not in kept or c.get("why") == "refused"):
                kept[key] = c
    return [kept[k] for k in sorted(kept, key=order)]


def sections(store, out, video: bool = True) -> tuple[list, dict]:
    """The report's control sections for the cells of ``store`` (none: ([], {})), their figures
    and video grids written into the report folder ``out``: ``control-success.png``,
    ``path-SCENARIO.png`` and ``video-SCENARIO.mp4``. Returns (sections, what results.json
    keeps: ``cells`` (per current cell: id, commit, row and measures), ``not_run``, ``others``
    (failed, damaged or superseded records); and ``_provenance``, each current cell's, for the
    report's provenance section)."""
    import os

    from symoden_bench.closedloop import cellstore
    from symoden_bench.envs.success import RULE

    store, out = Path(store), Path(out)
    items = cellstore.collect(store)
    if not items:
        return [], {}
    current = sorted((i for i in items if i["current"]), key=lambda i: order(i["key"]))
    others = [i for i in items if not i["current"]]
    skipped = not_run(store, {i["key"] for i in current})
    parts = [("h2", "Control benchmark"),
             ("p", f"Each cell: one (scenario, family, controller), a record of this store "
                   f"(runs/<cell id>) naming its model run, that file's SHA-256 and the code "
                   f"commit. Success: {RULE}. Medians over the episodes that "
                   f"reached the target. ms per step: the controller's wall time per control "
                   f"step, the batch's call shared among its episodes. Path error: the model's "
                   f"one-step (dt) prediction from each executed state under the applied u "
                   f"against the true next state (squared error summed over the observation), "
                   f"median over the steps inside and outside the training data.")]
    data = {"cells": [{"id": i["id"], "commit": ((i["provenance"] or {}).get("code") or {}).get(
        "git_commit"), "model": i["spec"].get("model"), **i["row"], "extra": i["extra"]}
        for i in current], "not_run": skipped,
        "_provenance": [i["provenance"] for i in current],
        "others": [{k: i[k] for k in ("id", "status", "reason")} |
                   {"superseded": i["status"] == "finished"} for i in others]}
    if current:
        parts.append(("p", timing(store, current)))
        out.mkdir(parents=True, exist_ok=True)
        parts.append(("table", (list(HEADERS), table_rows(current), None)))
        nominal = [i for i in current if is_nominal(i)]
        shifted = [i for i in current if not is_nominal(i)]
        parts.append(("p", "Held, per family and scenario, by the family's best controller "
                           "(shaping: energy shaping; pump: energy swing-up + LQR; MPPI: MPPI + "
                           "LQR; policy: a model-free policy's own; controllers that tie, "
                           "each):"))
        parts += [("table", (*best_table(cells), None)) for cells in (nominal, shifted) if cells]
        parts.append(("figure", ("Held (dark, with its 95% Wilson interval) and reached (light) "
                                 "per cell", success_figure([i["row"] for i in current],
                                                            out / "control-success.png"))))
        parts += model_free(store, nominal, out)
    if skipped:
        parts += [("p", "Not run:"), ("ul", [f"{c['scenario']} / {c['family']} / "
                                             f"{c['controller']}: {c['why']}: {c['reason']}"
                                             for c in skipped])]
    if others:
        parts += [("p", "Other records (not in the table):"), ("ul", [
            f"{i['id']}: " + ("superseded by a later cell of the same key" if i["status"] ==
                              "finished" else f"{i['status']}: {i['reason']}") for i in others])]
    traces = [t for t in (cellstore.trace(store, i) for i in current) if t is not None]
    figures, videos = assets(out, traces, video=video)
    abouts = {i["key"][0]: (i["extra"] or {}).get("about", "") for i in current}
    for name in figures:
        parts += [("h2", f"Control: {name}"), ("p", abouts.get(name, "") + "."),
                  ("figure", (f"{name}: the model's one-step error along the executed path of "
                              f"initial state 0, and that path's distance to the training data",
                              out / figures[name][0]))]
        v = videos[name][0]
        if v.endswith(".mp4"):
            parts += [("p", f"[Video: {name}, initial state 0, every cell's attempt]({v})"),
                      ("video", ({"scenario": name, "run": "every cell, initial state 0"},
                                 os.path.relpath(out / v, store)))]
        else:
            parts.append(("p", f"(video {v})"))
    return parts, data


MODEL_FREE_HEADERS = ("scenario", "environment steps", "to 90% of its final return",
                      "a learned model's transitions", "ratio", "reached", "held", "mean return",
                      "training's last 20 returns", "training wall (s)")
"""The columns of the model-free table."""


def model_free(store, nominal, out) -> list:
    """The report's parts on the model-free cells among ``nominal`` (a SAC policy each): what it
    trained on against a learned model's data, its score, and ``sac-learning-curves.png`` with the
    truth's and SymODEN's best mean return on the same starts ([] without such cells)."""
    from symoden_bench._io import read_json
    from symoden_bench.closedloop import cellstore, sac
    from symoden_bench.closedloop.cells import MODEL_FREE
    free = [c for c in nominal if c["key"][1] in MODEL_FREE]
    if not free:
        return []
    best = {k: rows[0] for k, rows in best_cells(
        nominal, lambda r: (r["held"], r["reached"], r["mean_return"])).items()}
    rows, folders, references = [], [], {}
    for c in free:
        r, e = c["row"], c["extra"]
        d = cellstore.model_folder(c["spec"]["model"], home=store)
        status = read_json(d / "status.json") or {}               # {}: the folder is absent
        cfg = (read_json(d / "config.json") or {}).get("config", {})
        learned = sac.learned_transitions(cfg["task"]) if cfg else None
        ep = sac.episodes(d) if any(d.glob("*monitor.csv")) else None       # None: not logged
        last, steps_to = (ep["return"][-20:].mean(), sac.steps_to(ep)) if ep is not None \
            else (None, None)
        rows.append([r["scenario"], f"{e['env_steps']:,}", _fmt(steps_to, ","), _fmt(learned, ","),
                     "-" if learned is None else f"{e['env_steps'] / learned:.2g}x",
                     f"{r['reached']}/{r['n']}", f"{r['held']}/{r['n']}",
                     _fmt(r["mean_return"], ".1f"), _fmt(last, ".1f"),
                     _fmt(status.get("wall_s"), ",.0f")])
        if cfg and last is not None:
            folders.append(d)
            references[d] = {f"{f} ({best[f, r['scenario']]['controller']})":
                             best[f, r["scenario"]]["mean_return"]
                             for f in ("truth", "symoden") if (f, r["scenario"]) in best}
    parts = [("h2", "Control: the model-free reference (SAC)"),
             ("p", "Stable-Baselines3's SAC trained on each swing-up's gymnasium id (the same "
                   "reward, limits and episode length), then scored as every cell. Environment "
                   "steps: what it trained on, and until the mean return of 20 training "
                   "episodes in a row first reached 90% of the last 20's; a learned model's "
                   "transitions: what a model of the paper's table trains on (initial "
                   "conditions x controls x steps); ratio: the first over the last. Mean "
                   "return: over the cell's starts; the training's: its last 20 episodes."),
             ("table", (list(MODEL_FREE_HEADERS), rows, None))]
    if folders:
        parts.append(("figure", (
            "SAC's training episodes' return against the environment steps it consumed, beside "
            "the mean return of the truth's and SymODEN's best controllers on the cell's starts",
            sac.learning_curves(folders, Path(out) / "sac-learning-curves.png", references))))
    return parts


def assets(out, traces, video: bool = True) -> tuple[dict, dict]:
    """Per scenario of ``traces`` (`cells.Trace`, one per cell): its path figure and (with
    ``video``) its video grid in ``out``; returns (scenario -> [the figure's file name],
    scenario -> [the video's file name] or [why there is none])."""
    from symoden_bench._gl import RenderError

    figures, videos = {}, {}
    for name in dict.fromkeys(t.scenario for t in traces):
        group = [t for t in traces if t.scenario == name]
        figures[name] = [path_figure(group, Path(out) / f"path-{name}.png", name).name]
        videos[name] = ["not rendered (--no-video)"]
        if video:
            try:
                videos[name] = [grid_video(group, Path(out) / f"video-{name}.mp4").name]
            except RenderError as e:
                videos[name] = [f"no video: {e}"]
    return figures, videos


def success_figure(rows, path) -> Path:
    """Success rate per cell with its 95% Wilson interval, one panel per scenario (three to a
    row), one horizontal bar per (family, controller), the truth's grey."""
    from symoden_bench.plots import _pyplot
    plt = _pyplot()
    scen = list(dict.fromkeys(r["scenario"] for r in rows))
    groups = [[r for r in rows if r["scenario"] == name] for name in scen]
    ncols = min(3, len(scen))
    nrows = math.ceil(len(scen) / ncols)
    bars = [max(len(g) for g in groups[i * ncols:(i + 1) * ncols]) for i in range(nrows)]
    fig, axes = plt.subplots(nrows, ncols, squeeze=False, constrained_layout=True,
                             figsize=(4.2 * ncols, sum(0.28 * b + 0.9 for b in bars)),
                             gridspec_kw={"height_ratios": [0.28 * b + 0.9 for b in bars]})
    for ax in axes.flat[len(scen):]:
        ax.set_visible(False)
    for k, (ax, name, group) in enumerate(zip(axes.flat, scen, groups)):
        reached = np.array([r["reached"] / r["n"] for r in group])
        rate = np.array([r["held"] / r["n"] for r in group])
        lo = rate - np.array([r["held_ci"][0] for r in group])
        hi = np.array([r["held_ci"][1] for r in group]) - rate
        y = np.arange(len(group))
        ax.barh(y, reached, height=0.7, color="0.85", label="reached")
        ax.barh(y, rate, xerr=[lo, hi], capsize=2, ecolor="C3", height=0.7, label="held",
                color=["0.45" if r["family"] == "truth" else "C0" for r in group])
        ax.set_yticks(y, [f"{r['family']} / {r['controller']}" for r in group], fontsize=7)
        ax.set(xlim=(0, 1.05), ylim=(bars[k // ncols] - 0.5, -0.5), title=name,
               xlabel="held (reached: light)")
        ax.title.set_fontsize(9)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def path_figure(traces, path, title: str) -> Path:
    """Initial state 0 of each cell (``traces``, one scenario's): the one-step prediction error
    along the executed path (top) and the path's distance to the training data, the support's
    radius dashed (bottom)."""
    from symoden_bench.plots import _pyplot
    plt = _pyplot()
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, constrained_layout=True)
    for i, tr in enumerate(traces):
        t = tr.dt * np.arange(len(tr.err))
        a.semilogy(t, np.maximum(tr.err, 1e-16), color=f"C{i}",
                   label=f"{tr.family} / {tr.controller}", lw=1)
        if tr.distance is not None:
            b.plot(t, tr.distance, color=f"C{i}", lw=1)
    if traces and traces[0].support_radius is not None:
        b.axhline(traces[0].support_radius, color="k", ls="--", lw=1,
                  label="edge of the training data")
        b.legend(frameon=False, fontsize=7)
    a.set(ylabel="one-step squared error", title=f"{title}: initial state 0")
    a.legend(frameon=False, fontsize=7)
    b.set(xlabel="t (s)", ylabel="distance to training data")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def grid_video(traces, path) -> Path:
    """Initial state 0 of every cell (``traces``, one scenario's), rendered side by side, one
    tile each (COLUMNS per row), each labelled with its family, controller and outcome."""
    from symoden_bench import render
    from symoden_bench.closedloop.record import hold_last_finite
    from symoden_bench.closedloop.model import ControlModel

    task = ControlModel.truth(traces[0].domain).task
    dt = traces[0].dt
    stride = max(1, math.ceil(1.0 / (dt * MAX_FPS)))
    tiles = []
    for tr in traces:
        q, _ = task.unobserve(tr.x)
        q = hold_last_finite(q, q[0])[::stride]
        t = dt * np.arange(len(tr.x))[::stride]
        outcome = "reached" if tr.reached else "not reached"
        image = render.frames(task.sys, q, width=TILE[0], height=TILE[1] - LABEL_H)
        # the label on a strip above the picture, not over it (an upright link reaches the top)
        strip = np.zeros((len(t), LABEL_H, TILE[0], 3), dtype=np.uint8)
        for k, tk in enumerate(t):
            strip[k] = render.label(strip[k], f"{tr.family} {tr.controller}: "
                                              f"{outcome}  t = {tk:4.1f} s")
        tiles.append(np.concatenate([strip, image], axis=1))
    rows = math.ceil(len(tiles) / COLUMNS)
    cols = min(COLUMNS, len(tiles))
    T = tiles[0].shape[0]
    grid = np.zeros((T, rows * TILE[1], cols * TILE[0], 3), dtype=np.uint8)
    for i, f in enumerate(tiles):
        r, k = divmod(i, cols)
        grid[:, r * TILE[1]:(r + 1) * TILE[1], k * TILE[0]:(k + 1) * TILE[0]] = f
    return render.write_video(path, grid, fps=1.0 / (dt * stride))
