"""The benchmark report of a results store: the appendix table beside the paper's numbers, the
time-horizon table, figures, every run's status, wall time and device, and the versions of every
dependency. Writes ``report.md``, a self-contained ``report.html`` (figures inlined),
``results.csv`` and ``results.json`` (every number), and ``figures/*.png``.

    >>> from symoden_bench import report
    >>> report.write("results/quick")           # -> results/quick/report/

A cell of the tables is ours (the mean over seeds of each seed's mean per-trajectory error,
"+-" the std over seeds where there are several), the paper's mean, and their ratio, each in a
column of its own; the lowest error of each row is marked. A cell without a finished run says
why: ``failed``, ``diverged``, ``mismatched`` (its spec.json is not the run its folder names),
``damaged`` (a file of the run unreadable), ``unfinished`` (running or interrupted) or
``missing`` (a run its sweeps list that has no folder).
"""

from __future__ import annotations

import base64
import csv
import html
import math
import os
import re
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from symoden_bench import paper, plots, tasks
from symoden_bench import store as store_
from symoden_bench._io import atomic_path, write_json
from symoden_bench.data import SPLITS
from symoden_bench.runspec import parse_run_id

_FAMILY_ORDER = ("naive", "geometric", "unstructured", "symoden", "hnn")


def collect(store) -> list[dict]:
    """One record per run folder of the store: its settings, status and scores. A run without
    result.json (running, or interrupted) is listed as ``unfinished``, never scored; one whose
    spec.json is not its folder's run as ``mismatched``, one with a damaged file as ``damaged``
    (`symoden_bench.store.read_run`)."""
    store = store_.open_store(store, create=False)
    records = []
    for d in store_.run_dirs(store):
        run = store_.read_run(d)
        cfg, external, result = run.spec.get("config", {}), run.external, run.result or {}
        rec = {"id": run.id, "task": cfg.get("task") or (external or {}).get("task"),
               "family": cfg.get("model") or (external or {}).get("name"),
               "external": bool(external), "n_train": cfg.get("n_train", 64),
               "tau": cfg.get("tau"), "seed": cfg.get("seed", 0), "epochs": cfg.get("epochs"),
               "status": run.status, "reason": run.reason, "wall_s": result.get("wall_s"),
               "peak_rss_MiB": result.get("peak_rss_MiB"),
               "train_wall_s": result.get("train_wall_s")}
        rec["_provenance"] = run.provenance     # read once; the Runs table and provenance use it
        meta = run.config
        rec.update(updates=meta.get("updates"), n_params=meta.get("n_params"),
                   device=meta.get("device"), threads=meta.get("threads"))
        m = run.metrics
        if m:
            for s in SPLITS:
                rec[f"{s}_mean"], rec[f"{s}_std"] = m[s]["mean"], m[s]["std"]
            if "prediction_unseen" in m:
                rec["prediction_unseen_mean"] = m["prediction_unseen"]["mean"]
            for k, v in m.get("controls_unseen", {}).items():
                rec[f"controls_{k}_mean"] = v["mean"]
            rec["energy_drift_mean"] = m["energy_drift_unforced"]["mean"]
            if "energy_error_unforced" in m:          # runs scored since it was added
                rec["energy_error_mean"] = m["energy_error_unforced"]["mean"]
            if "learned" in m:
                for k in ("beta", "M_inv_rel_error", "V_rel_error", "g_rel_error"):
                    rec[k] = m["learned"][k]
            rec["_metrics"] = m          # read once; the figures use it
        records.append(rec)
    present = {r["id"] for r in records}
    for run_id in store_.listed_runs(store):
        if run_id not in present:
            records.append(_missing(run_id))
    return records


def _missing(run_id: str) -> dict:
    """The record of a run a sweep listed that has no folder, from its id
    (`symoden_bench.runspec.parse_run_id`)."""
    named = parse_run_id(run_id)
    return {"id": run_id, "task": named["task"], "family": named["model"], "external": False,
            "n_train": named["n_train"], "tau": named["tau"], "seed": named["seed"],
            "epochs": None,
            "status": "missing", "reason": "listed by a sweep, no folder", "wall_s": None,
            "peak_rss_MiB": None, "train_wall_s": None, "updates": None, "n_params": None,
            "device": None, "threads": None}


def aggregate(records: list[dict]) -> list[dict]:
    """Groups of finished runs that differ only in the seed: mean and std over seeds of each
    split's mean error, and the mean per-trajectory std."""
    groups = defaultdict(list)
    for r in records:
        if r["status"] == "finished" and "_metrics" in r:        # scored (evaluation not off)
            groups[(r["task"], r["family"], r["n_train"], r["tau"], r["epochs"])].append(r)
    out = []
    for (task, family, n, tau, epochs), rs in groups.items():
        g = {"task": task, "family": family, "n_train": n, "tau": tau, "epochs": epochs,
             "updates": rs[0]["updates"], "n_params": rs[0]["n_params"],
             "seeds": sorted(r["seed"] for r in rs), "runs": [r["id"] for r in rs]}
        for s in SPLITS:
            means = np.array([r[f"{s}_mean"] for r in rs])
            g[f"{s}_mean"] = float(means.mean())
            g[f"{s}_seed_std"] = float(means.std()) if len(rs) > 1 else None
            g[f"{s}_traj_std"] = float(np.mean([r[f"{s}_std"] for r in rs]))
        out.append(g)
    return sorted(out, key=_group_order)


def _group_order(g):
    fam = _FAMILY_ORDER.index(g["family"]) if g["family"] in _FAMILY_ORDER else len(_FAMILY_ORDER)
    known = tasks.names(ablations=True)
    return (known.index(g["task"]) if g["task"] in known else 99, fam,
            g["family"], g["n_train"], g["tau"] or 0, g["epochs"] or 0)


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.3e}"


def _ours(g: dict, split: str) -> str:
    seed_std = g[f"{split}_seed_std"]
    return _fmt(g[f"{split}_mean"]) + (f" +- {_fmt(seed_std)}" if seed_std is not None else "")


def _ratio(ours, ref) -> float | None:
    if ours is None or not ref or not math.isfinite(ours):
        return None
    return ours / ref


def _machine(m: dict) -> str:
    return f"{m.get('cpu')}, {m.get('cores')} cores, {m.get('platform')}"


def _commit(c: dict) -> str:
    return (f"symoden-bench {c.get('symoden_bench')}, commit {c.get('git_commit')}"
            + (" (dirty tree)" if c.get("git_dirty") else ""))


def _counted(c: Counter) -> str:
    """'a (3 runs); b (1 run)', most runs first; '-' for none."""
    return "; ".join(f"{k} ({n} run{'s' if n > 1 else ''})" for k, n in c.most_common()) or "-"


def _fmt_s(x) -> str:
    """Seconds, to the second."""
    return "-" if x is None or not math.isfinite(x) else f"{x:.0f}"


def _fmt_ratio(r) -> str:
    if r is None:
        return "-"
    return f"{r:.2g}x" if r < 10 else f"{r:.0f}x"


_STATUS_RANK = ("failed", "diverged", "mismatched", "damaged", "unfinished", "missing")


def _unscored(records, keep) -> dict:
    """(key -> status) of the cells with runs but none finished: the worst of their states."""
    out = {}
    for r in records:
        if r["status"] in _STATUS_RANK and keep(r):
            key = (r["task"], r["family"])
            rank = _STATUS_RANK.index(r["status"])
            if key not in out or rank < _STATUS_RANK.index(out[key]):
                out[key] = r["status"]
    return out


def _mark_best(rows: list[dict], by: tuple[str, ...]) -> None:
    """Set ``best`` on the row of lowest ``mean`` among the rows that agree on ``by`` (where at
    least two have a mean)."""
    lowest, scored = {}, defaultdict(int)
    for r in rows:
        r["best"] = False
        if r["mean"] is not None and math.isfinite(r["mean"]):
            k = tuple(r[b] for b in by)
            scored[k] += 1
            if k not in lowest or r["mean"] < lowest[k]["mean"]:
                lowest[k] = r
    for k, r in lowest.items():
        r["best"] = scored[k] > 1          # a row with one scored cell has no best


def headline(groups: list[dict], records: list[dict] = ()) -> list[dict]:
    """The appendix table, one row per task, family and split: ours (``mean``, ``seed_std``,
    ``traj_std``, ``cell``), the paper's (``paper_mean``, ``paper_std``), ``ratio`` of the means,
    ``best`` (lowest of its task and split), ``worse`` (above the paper's), ``status``. Per task
    and family the group at the paper's settings (64, tau 3) if there is one, else the one with
    the largest budget; a task and family whose runs have not finished (in ``records``) gets
    rows with its ``status`` and no numbers."""
    chosen = {}
    for g in groups:
        if g["task"] not in tasks.names():          # the ablations have tables of their own
            continue
        key = (g["task"], g["family"])
        best = chosen.get(key)
        score = ((g["n_train"], g["tau"]) == (64, 3), g["updates"] or 0, len(g["seeds"]))
        if best is None or score > best[0]:
            chosen[key] = (score, g)
    cells = [(g, "finished") for _, g in chosen.values()]
    for (task, family), status in _unscored(
            records, lambda r: r["task"] in tasks.names() and
            (r["task"], r["family"]) not in chosen).items():
        cells.append(({"task": task, "family": family, "n_train": None, "tau": None,
                       "epochs": None, "updates": None, "seeds": [], "n_params": None}, status))
    rows = []
    for g, status in sorted(cells, key=lambda c: _group_order(c[0])):
        pt = tasks.get(g["task"]).paper_task
        for s in SPLITS:
            ref = paper.table_entry(pt, g["family"], s)
            mean = g.get(f"{s}_mean")
            rows.append({"task": g["task"], "paper_task": pt, "family": g["family"], "split": s,
                         "n_train": g["n_train"], "tau": g["tau"], "updates": g["updates"],
                         "seeds": len(g["seeds"]), "n_params": g["n_params"], "status": status,
                         "mean": mean, "seed_std": g.get(f"{s}_seed_std"),
                         "traj_std": g.get(f"{s}_traj_std"),
                         "cell": _ours(g, s) if status == "finished" else status,
                         "paper_mean": ref[0] if ref else None,
                         "paper_std": ref[1] if ref else None,
                         "paper": f"{ref[0]:g} +- {ref[1]:g}" if ref else "-",
                         "ratio": _ratio(mean, ref[0] if ref else None),
                         "worse": bool(ref and mean is not None and mean > ref[0])})
    _mark_best(rows, ("task", "split"))
    return rows


def tau_table(groups: list[dict]) -> list[dict]:
    """Task 2 SymODEN against tau, beside the paper's (only with more than one tau): per tau and
    split ``{split}`` (ours), ``{split}_mean``, ``paper_{split}``, ``{split}_ratio``,
    ``{split}_worse``."""
    gs = [g for g in groups if g["task"] == "pendulum-embed" and g["family"] == "symoden"]
    if len({g["tau"] for g in gs}) < 2:
        return []
    rows = []
    for g in sorted(gs, key=lambda g: g["tau"]):
        row = {"tau": g["tau"], "n_train": g["n_train"], "updates": g["updates"]}
        for s in SPLITS:
            row[s], row[f"{s}_mean"] = _ours(g, s), g[f"{s}_mean"]
            ref = paper.TAU[s][paper.TAU["tau"].index(g["tau"])] \
                if g["tau"] in paper.TAU["tau"] else None
            row[f"paper_{s}"], row[f"{s}_ratio"] = ref, _ratio(g[f"{s}_mean"], ref)
            row[f"{s}_worse"] = ref is not None and g[f"{s}_mean"] > ref
        rows.append(row)
    return rows


def hnn_table(groups: list[dict], records: list[dict] = ()) -> list[dict]:
    """Appendix C (HNN): train and prediction error per family on annulus and rectangle data, beside
    the paper's (only where the store has runs of those tasks): per data set and split
    ``{data}_{split}`` (ours, or the runs' status), ``..._mean``, ``..._paper``, ``..._ratio``."""
    rows = []
    ablation = set(paper.HNN_TASKS.values())
    families = sorted({r["family"] for r in [*groups, *records] if r["task"] in ablation},
                      key=lambda f: _FAMILY_ORDER.index(f) if f in _FAMILY_ORDER else 99)
    unscored = _unscored(records, lambda r: r["task"] in ablation)
    for family in families:
        row = {"family": family}
        for kind, task in paper.HNN_TASKS.items():
            g = max((g for g in groups if g["task"] == task and g["family"] == family),
                    key=lambda g: (g["updates"] or 0), default=None)
            ref = paper.HNN_ABLATION[kind].get(family)
            for k, s in enumerate(("train", "prediction")):
                mean = g[f"{s}_mean"] if g else None
                key = f"{kind}_{s}"
                row[key] = _ours(g, s) if g else unscored.get((task, family), "-")
                row[f"{key}_mean"], row[f"{key}_paper"] = mean, ref[k] if ref else None
                row[f"{key}_ratio"] = _ratio(mean, ref[k] if ref else None)
        rows.append(row)
    return rows


def compact_table(head: list[dict], cells=()) -> str:
    """The README's table (Markdown): per task and family, test and prediction error, ours
    beside the paper's; the lowest of each task and split in bold; a run not in the store yet, or
    not finished, is *not run yet*. ``cells``: (task, family) pairs to list even without a run
    in ``head``."""
    lines = ["| task | family | test | paper | prediction | paper |", "|---|---|---|---|---|---|"]
    cell = {(r["task"], r["family"], r["split"]): r for r in head}
    pairs = dict.fromkeys([*((r["task"], r["family"]) for r in head), *cells])
    order = {k: _group_order({"task": k[0], "family": k[1], "n_train": 0, "tau": 0, "epochs": 0})
             for k in pairs}
    for task, family in sorted(pairs, key=order.get):
        out = [f"{tasks.get(task).paper_task} `{task}`", family]
        for s in ("test", "prediction"):
            r = cell.get((task, family, s))
            if r is None:
                ref = paper.table_entry(tasks.get(task).paper_task, family, s)
                out += ["*not run yet*", _fmt(ref[0] if ref else None)]
                continue
            ours = r["cell"] if r["status"] == "finished" else \
                "*not run yet*" if r["status"] in ("missing", "unfinished") else f"*{r['status']}*"
            out += [f"**{ours}**" if r["best"] else ours, _fmt(r["paper_mean"])]
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines)


def reference_table(store, preset) -> str:
    """`compact_table` of the store ``store`` with every cell of ``preset`` (a `sweep.Preset`)
    that the paper has a number for listed, run or not (the families it lacks join once they
    have run): the README's reference table."""
    records = collect(store)
    cells = [(s.config.task, s.config.model) for s in preset.runs()
             if paper.table_entry(tasks.get(s.config.task).paper_task, s.config.model, "test")]
    head = [r for r in headline(aggregate(records), records)
            if r["mean"] is not None or r["paper_mean"] is not None]
    return compact_table(head, cells)


def _table_md(headers, rows, marks=None) -> str:
    """A Markdown table; a cell marked ``best`` is bold."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for i, r in enumerate(rows):
        m = marks[i] if marks else [None] * len(r)
        lines.append("| " + " | ".join(f"**{c}**" if k == "best" else str(c)
                                       for c, k in zip(r, m)) + " |")
    return "\n".join(lines)


def _table_html(headers, rows, marks=None) -> str:
    """An HTML table; ``marks`` (per cell: None, "best", "worse" or "bad") set each cell's class."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = []
    for i, r in enumerate(rows):
        m = marks[i] if marks else [None] * len(r)
        tds = "".join(f"<td{f' class={k}' if k else ''}>{html.escape(str(c))}</td>"
                      for c, k in zip(r, m))
        body.append(f"<tr>{tds}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _triple(ours: str, mean, ref, ratio, best: bool, finished: bool = True):
    """The three cells (ours, paper, ratio) of one result and their marks."""
    mark = "best" if best else ("bad" if not finished else None)
    return ([ours, _fmt(ref), _fmt_ratio(ratio)],
            [mark, None, "worse" if ratio is not None and ratio > 1 else None])


def _row(lead: list, triples):
    """One table row and its marks: the ``lead`` cells (unmarked), then each (cells, marks)."""
    row, mark = list(lead), [None] * len(lead)
    for c, m in triples:
        row += c
        mark += m
    return row, mark


def appendix_table(head: list[dict]):
    """(headers, rows, marks) of the appendix table: a row per task and split, per family our
    error, the paper's and their ratio."""
    families = [f for f in _FAMILY_ORDER if any(r["family"] == f for r in head)]
    families += sorted({r["family"] for r in head} - set(families))
    headers = ["task", "split"] + [f"{f} {c}" for f in families for c in ("ours", "paper", "ratio")]
    rows, marks = [], []
    for task in dict.fromkeys(r["task"] for r in head):
        for s in SPLITS:
            cells = {r["family"]: r for r in head if r["task"] == task and r["split"] == s}
            row, mark = _row([task, s], (
                (["-"] * 3, [None] * 3) if f not in cells else
                _triple(cells[f]["cell"], cells[f]["mean"], cells[f]["paper_mean"],
                        cells[f]["ratio"], cells[f]["best"], cells[f]["status"] == "finished")
                for f in families))
            rows.append(row)
            marks.append(mark)
    return headers, rows, marks


def tau_table_cells(taus: list[dict]):
    """(headers, rows, marks) of the time-horizon table."""
    headers = ["tau", "n_train", "updates"] + [f"{s} {c}" for s in SPLITS
                                               for c in ("ours", "paper", "ratio")]
    rows, marks = [], []
    for r in taus:
        row, mark = _row([r["tau"], r["n_train"], r["updates"]], (
            _triple(r[s], r[f"{s}_mean"], r[f"paper_{s}"], r[f"{s}_ratio"], False)
            for s in SPLITS))
        rows.append(row)
        marks.append(mark)
    return headers, rows, marks


def hnn_table_cells(hnns: list[dict]):
    """(headers, rows, marks) of the HNN ablation's table: a row per data set and split, per
    family our error, the paper's and their ratio; the lower family of each row marked."""
    headers = ["data", "split"] + [f"{r['family']} {c}" for r in hnns
                                   for c in ("ours", "paper", "ratio")]
    rows, marks = [], []
    for kind in paper.HNN_TASKS:
        for s in ("train", "prediction"):
            k = f"{kind}_{s}"
            means = [r[f"{k}_mean"] for r in hnns if r[f"{k}_mean"] is not None]
            row, mark = _row([kind, s], (
                _triple(r[k], r[f"{k}_mean"], r[f"{k}_paper"], r[f"{k}_ratio"],
                        r[f"{k}_mean"] is not None and len(hnns) > 1
                        and r[f"{k}_mean"] == min(means), r[f"{k}_mean"] is not None)
                for r in hnns))
            rows.append(row)
            marks.append(mark)
    return headers, rows, marks


def _figures(records, groups, fig_dir: Path) -> list[tuple[str, Path]]:
    """(caption, path) of every figure the store's results allow."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    out = []
    by_task = defaultdict(dict)
    for row in headline(groups):
        if row["split"] == "train":
            g = next(g for g in groups if (g["task"], g["family"], g["n_train"], g["tau"],
                                           g["updates"]) == (row["task"], row["family"],
                                                             row["n_train"], row["tau"],
                                                             row["updates"]))
            rec = next(r for r in records if r["id"] == g["runs"][0])
            by_task[row["task"]][row["family"]] = rec["_metrics"]
    for g in groups:                         # the HNN ablation's tasks, as its figure has them
        if g["task"] in paper.HNN_TASKS.values() and g["family"] not in by_task[g["task"]]:
            rec = next(r for r in records if r["id"] == g["runs"][0])
            by_task[g["task"]][g["family"]] = rec["_metrics"]
    for task, curves in by_task.items():
        p = plots.task_curves_figure(tasks.get(task).id if task in tasks.names(True) else task,
                                     curves, fig_dir / f"{task}-curves.png")
        out.append((f"{task}: MSE(t) and total energy along a test trajectory, every family "
                    f"(first seed), ground truth dashed", p))
        m = curves.get("symoden", {})
        if "grid" in m.get("learned", {}):
            p = plots.learned_figure(tasks.get(task).id, m["learned"], fig_dir / f"{task}-learned.png")
            out.append((f"{task}: SymODEN's learned M^-1, V, g against the truth", p))
    for task in [t for t in tasks.names() if any(g["task"] == t for g in groups)]:
        fams = defaultdict(list)
        for g in groups:
            if g["task"] == task:
                fams[g["family"]].append(g)
        ours = {f: ([g["n_train"] for g in gs], [g["train_mean"] for g in gs],
                    [g["prediction_mean"] for g in gs])
                for f, gs in ((f, sorted(gs, key=lambda g: g["n_train"])) for f, gs in fams.items())
                if len({g["n_train"] for g in gs}) > 1}
        if ours:
            pt = tasks.get(task).paper_task
            ref = {f: (paper.N_TRAIN, *v) for f, v in paper.SIZES.get(pt, {}).items()}
            p = plots.sizes_figure(tasks.get(task).id, ours, ref, fig_dir / f"{task}-sizes.png")
            out.append((f"{task}: train and prediction error against the number of training "
                        f"initial conditions (ours solid, the paper's dashed)", p))
    return out


def _strict(obj):
    """``obj`` with every non-finite float as None: strict JSON (no NaN, no Infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


MARKER = ".symoden-report"
"""The file that makes a folder a report folder: `write` replaces the files of no other folder."""


def _is_report_folder(out: Path) -> bool:
    """Whether ``out`` is new, empty, or a report `write` wrote (its `MARKER`; or, written before
    the marker, a report.md beside a results.json of the report's keys)."""
    if not out.exists() or not any(out.iterdir()) or (out / MARKER).is_file():
        return True
    results = store_.read_json(out / "results.json")
    return (out / "report.md").is_file() and isinstance(results, dict) and \
        {"store", "runs", "table"} <= set(results)


def write(store, out_dir=None, force: bool = False) -> Path:
    """Write the report of ``store`` into ``out_dir`` (default ``store/report``); returns it. A
    folder that holds anything but a report is refused, unless ``force``."""
    store = store_.open_store(store, create=False)
    out = Path(out_dir) if out_dir else store / "report"
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file, not a folder for the report")
    if not force and not _is_report_folder(out):
        raise ValueError(f"{out} holds files that are not a report of symoden-bench; choose a "
                         f"new or empty folder, or pass --force to write the report there")
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("a report folder of symoden-bench: 'symoden-bench report' "
                              "rewrites its files\n")
    records = collect(store)
    groups = aggregate(records)
    head = headline(groups, records)
    taus = tau_table(groups)
    hnns = hnn_table(groups, records)
    controls = store_.control_results(store, [r["id"] for r in records])
    figures = _figures(records, groups, out / "figures")
    scored = [r for r in head if r["mean"] is not None and r["paper_mean"] is not None]
    if scored:
        figures.insert(0, ("Ours against the paper's, every cell of the appendix table (log-log; "
                           "below the diagonal ours is lower)",
                           plots.paper_figure(scored, out / "figures" / "vs-paper.png")))
    # each run's provenance is its last sitting's: runs resumed elsewhere name another machine
    provs = [r.get("_provenance") or {} for r in records]
    prov = next((p for p in provs if p), {})
    info = store_.info(store)

    # every number, machine-readable
    public = [{k: (str(v) if isinstance(v, Path) else v) for k, v in r.items()
               if not k.startswith("_")} for r in records]
    write_json(out / "results.json", _strict({"store": str(store), "sweeps": [
        {k: s[k] for k in ("preset", "source", "backend", "started")} for s in info.get("sweeps", [])],
        "runs": public, "groups": groups, "table": head, "tau": taus, "hnn": hnns,
        "control": controls,
        "provenance": prov}))
    keys = sorted({k for r in public for k in r}, key=lambda k: (k not in ("id", "task", "family"), k))
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(public)

    n_by = defaultdict(int)
    for r in records:
        n_by[r["status"]] += 1
    status_line = ", ".join(f"{n} {s}" for s, n in sorted(n_by.items()))
    sweeps = ", ".join(sorted({s["preset"] for s in info.get("sweeps", [])})) or "-"
    intro = (f"Results store `{store}` (presets: {sweeps}): {len(records)} runs, {status_line}. "
             f"Errors are per-trajectory squared errors (summed over the trajectory's points and "
             f"the observation's dimensions). *ours* is the mean over seeds of each seed's mean, "
             f"+- the std over seeds where there are several (the per-trajectory stds are in "
             f"results.json); *paper* the paper's mean; *ratio* ours / paper. The lowest error of "
             f"each row is in bold.")

    settings = []
    for task in dict.fromkeys(r["task"] for r in head):
        rs = [r for r in head if r["task"] == task and r["split"] == "train"]
        settings.append(f"{task}: " + "; ".join(
            f"{r['family']} n_train {r['n_train']}, tau {r['tau']}, {r['updates']} updates, "
            f"{r['seeds']} seed(s), {r['n_params']} parameters" if r["status"] == "finished"
            else f"{r['family']} {r['status']}" for r in rs))
    # a run resumed from its checkpoints trains over several sittings; wall_s is the last one's
    run_headers = ["run", "status", "training time (s)", "last sitting (s)", "machine", "device",
                   "threads", "updates", "peak memory (MiB)", "reason"]
    run_rows = [[r["id"], r["status"], _fmt_s(r["train_wall_s"]), _fmt_s(r["wall_s"]),
                 (r.get("_provenance") or {}).get("machine", {}).get("cpu") or "-",
                 r["device"] or "-",
                 r["threads"] or "-", r["updates"] or "-", _fmt(r["peak_rss_MiB"]),
                 r["reason"][:160]] for r in records]
    run_marks = [[None, None if r["status"] == "finished" else "bad"] + [None] * 8
                 for r in records]
    dep = prov.get("dependencies", {})
    machines = Counter(_machine(p["machine"]) for p in provs if p.get("machine"))
    commits = Counter(_commit(p["code"]) for p in provs if p.get("code"))
    from symoden_bench import control    # here, not at the top: it imports torch
    c_headers = ["scenario", "controller from", "damping", "success", "time to target (s)",
                 "peak |u|", "effort", "video", "note"]
    c_rows = [[c["scenario"], c["run"], control.damping_text(c), c.get("success"),
               _fmt(c.get("time_to_target_s")),
               _fmt(c.get("peak_abs_u")), _fmt(c.get("effort")), ", ".join(c["videos"]) or "-",
               c.get("error") or c.get("video_error") or ""] for c in controls]

    # the report as a list of sections, each rendered to Markdown and to HTML
    sections = [("h1", "symoden-bench report"), ("p", intro)]
    if head:
        sections += [("h2", "The appendix table, beside the paper's"),
                     ("table", appendix_table(head)),
                     ("p", "Settings behind each cell:"), ("ul", settings)]
    if taus:
        sections += [("h2", "Time horizon (task 2, SymODEN)"), ("table", tau_table_cells(taus))]
    if hnns:
        sections += [("h2", "HNN ablation (appendix C: unforced pendulum, 45 points, prediction "
                            "over 90)"), ("table", hnn_table_cells(hnns))]
    if controls:
        sections += [("h2", "Control from learned models (in the MuJoCo loop)"),
                     ("table", (c_headers, c_rows, None)),
                     *[("video", (c, v)) for c in controls for v in c["videos"]],
                     *[("figure", (f"{c['scenario']}: {c['run']}", store / c["plot"]))
                       for c in controls if c.get("plot")]]
    sections += [("h2", "Figures"), *[("figure", (c, p)) for c, p in figures]]
    if not figures:
        sections.append(("p", "No finished runs to plot."))
    sections += [("h2", "Runs"), ("table", (run_headers, run_rows, run_marks)),
                 ("h2", "Provenance"),
                 ("p", f"Code: {_counted(commits)}. Machine of each run's last sitting: "
                       f"{_counted(machines)}. Dependencies (of the first run):"),
                 ("table", (["package", "version"], [[k, v] for k, v in dep.items()], None))]
    for name, text in (("report.md", _markdown(sections, store, out)),
                       ("report.html", _html(sections, store))):
        with atomic_path(out / name) as tmp:
            Path(tmp).write_text(text)
    return out


def _markdown(sections, store: Path, out: Path) -> str:
    md = []
    for kind, body in sections:
        if kind == "h1":
            md += [f"# {body}", ""]
        elif kind == "h2":
            md += [f"## {body}", ""]
        elif kind == "p":
            md += [body, ""]
        elif kind == "ul":
            md += [*[f"- {x}" for x in body], ""]
        elif kind == "table":
            md += [_table_md(*body), ""]
        elif kind == "figure":
            caption, path = body
            md += [f"![{caption}]({os.path.relpath(path, out)})", "", f"*{caption}*", ""]
    return "\n".join(md)


def _html(sections, store: Path) -> str:
    def img(p: Path) -> str:
        return "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode()

    def video(rel: str) -> str:
        p = store / rel
        if not store_.own_file(store, p):
            return f"<p>{html.escape(rel)}: not a plain file of the store, left out</p>"
        kind = "video/mp4" if p.suffix == ".mp4" else "image/gif"
        data = "data:" + kind + ";base64," + base64.b64encode(p.read_bytes()).decode()
        if p.suffix == ".gif":
            return f'<img src="{data}" alt="{html.escape(rel)}">'
        return f'<video controls muted loop src="{data}" title="{html.escape(rel)}"></video>'

    body = []
    for kind, b in sections:
        if kind in ("h1", "h2"):
            body.append(f"<{kind}>{html.escape(b)}</{kind}>")
        elif kind == "p":
            text = re.sub(r"`([^`]*)`", r"<code>\1</code>", html.escape(b))
            body.append("<p>" + re.sub(r"\*([^*]+)\*", r"<i>\1</i>", text) + "</p>")
        elif kind == "ul":
            body.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in b) + "</ul>")
        elif kind == "table":
            body.append(_table_html(*b))
        elif kind == "figure":
            caption, path = b
            body.append(f'<figure><img src="{img(path)}" alt="{html.escape(caption)}">'
                        f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        elif kind == "video":
            c, v = b
            body.append(f"<figure>{video(v)}<figcaption>{html.escape(c['scenario'])}: "
                        f"{html.escape(c['run'])}</figcaption></figure>")
    return ("<!doctype html><html lang=en><head><meta charset=utf-8>"
            "<title>symoden-bench report</title><style>"
            "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
            "table{border-collapse:collapse;font-size:13px;margin:1em 0}"
            "td,th{border:1px solid #ccc;padding:3px 6px;text-align:left}"
            "td.worse{background:#fde2e1}td.best{font-weight:bold;background:#e2f5e1}"
            "td.bad{background:#fff2cc}figure{margin:1em 0}img,video{max-width:100%}"
            "figcaption{font-size:13px;color:#444}</style></head><body>"
            + "".join(body) + "</body></html>")
