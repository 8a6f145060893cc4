"""The report's tables, as rows of data and as cells: the appendix table beside the paper's
numbers (`headline`, `appendix_table`; `energy_time_cells`, its cells' energy error and
training time), the time horizon (`tau_table`), the HNN ablation
(`hnn_table`) and the README's short table (`compact_table`, `reference_table`)."""

from __future__ import annotations

import math
from collections import defaultdict

from symoden_bench import paper, tasks
from symoden_bench.data import SPLITS
from symoden_bench.records import FAMILY_ORDER, aggregate, collect, group_order


def fmt(x) -> str:
    """A number as the tables print it: three significant digits, '-' for none."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.3e}"


def _ours(g: dict, split: str) -> str:
    seed_std = g[f"{split}_seed_std"]
    return fmt(g[f"{split}_mean"]) + (f" +- {fmt(seed_std)}" if seed_std is not None else "")


def _ratio(ours, ref) -> float | None:
    if ours is None or not ref or not math.isfinite(ours):
        return None
    return ours / ref


def fmt_ratio(r) -> str:
    """A ratio of ours to the paper's, as ``0.52x`` or ``31x``; '-' for none."""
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
    for g, status in sorted(cells, key=lambda c: group_order(c[0])):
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
                         "worse": bool(ref and mean is not None and mean > ref[0]),
                         "energy_error": g.get("energy_error_mean"),
                         "train_wall_s": g.get("train_wall_s"), "machines": g.get("machines", []),
                         "runs": g.get("runs", [])})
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
                      key=lambda f: FAMILY_ORDER.index(f) if f in FAMILY_ORDER else 99)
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
    beside the paper's, then ours alone: the energy error along the unforced predictions (J) and
    the training wall time (s); the lowest of each task and split in bold; a run not in the store
    yet, or not finished, is *not run yet*. ``cells``: (task, family) pairs to list even without
    a run in ``head``."""
    lines = ["| task | family | test | paper | prediction | paper | energy error (J) | "
             "training (s) |", "|---|---|---|---|---|---|---|---|"]
    cell = {(r["task"], r["family"], r["split"]): r for r in head}
    pairs = dict.fromkeys([*((r["task"], r["family"]) for r in head), *cells])
    order = {k: group_order({"task": k[0], "family": k[1], "n_train": 0, "tau": 0, "epochs": 0})
             for k in pairs}
    for task, family in sorted(pairs, key=order.get):
        out = [f"{tasks.get(task).paper_task} `{task}`", family]
        for s in ("test", "prediction"):
            r = cell.get((task, family, s))
            if r is None:
                ref = paper.table_entry(tasks.get(task).paper_task, family, s)
                out += ["*not run yet*", fmt(ref[0] if ref else None)]
                continue
            ours = r["cell"] if r["status"] == "finished" else \
                "*not run yet*" if r["status"] in ("missing", "unfinished") else f"*{r['status']}*"
            out += [f"**{ours}**" if r["best"] else ours, fmt(r["paper_mean"])]
        r = cell.get((task, family, "test")) or {}
        out += [fmt(r.get("energy_error")), fmt_seconds(r.get("train_wall_s"))]
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines)


def fmt_seconds(x, grouped: bool = True) -> str:
    """Seconds, to the second (``grouped``: with thousands separators); '-' for none."""
    return "-" if x is None or not math.isfinite(x) else f"{x:,.0f}" if grouped else f"{x:.0f}"


def energy_time_cells(head: list[dict]):
    """(headers, rows, marks) of the appendix table's cells, one row per task and family: test
    and prediction error, the energy error along the unforced predictions, the training wall
    time and the processors its runs last ran on."""
    headers = ["task", "family", "test", "prediction", "energy error (J)", "training time (s)",
               "processor"]
    cell = {(r["task"], r["family"], r["split"]): r for r in head}
    rows = [[r["task"], r["family"], r["cell"], cell[task, family, "prediction"]["cell"],
             fmt(r["energy_error"]), fmt_seconds(r["train_wall_s"]),
             ", ".join(r["machines"]) or "-"]
            for (task, family, split), r in cell.items() if split == "test"]
    return headers, rows, None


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


def _triple(ours: str, mean, ref, ratio, best: bool, finished: bool = True):
    """The three cells (ours, paper, ratio) of one result and their marks."""
    mark = "best" if best else ("bad" if not finished else None)
    return ([ours, fmt(ref), fmt_ratio(ratio)],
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
    families = [f for f in FAMILY_ORDER if any(r["family"] == f for r in head)]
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
