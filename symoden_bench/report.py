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

The report is made of the store's records (`symoden_bench.records`), its tables
(`symoden_bench.tables`) and their rendering as Markdown and HTML (`symoden_bench.markup`); the
tables' functions are also read from here.
"""

from __future__ import annotations

import csv
import math
from collections import Counter, defaultdict
from pathlib import Path

from symoden_bench import paper, plots, tasks
from symoden_bench import store as store_
from symoden_bench._io import atomic_path, write_json
from symoden_bench.markup import to_html, to_markdown
from symoden_bench.records import aggregate, collect
from symoden_bench.tables import (appendix_table, compact_table,  # noqa: F401
                                  energy_time_cells, fmt_seconds, headline, hnn_table,
                                  hnn_table_cells, reference_table, tau_table, tau_table_cells)
from symoden_bench.tables import fmt as _fmt          # the name write() uses


def _machine(m: dict) -> str:
    return f"{m.get('cpu')}, {m.get('cores')} cores, {m.get('platform')}"


def _commit(c: dict) -> str:
    return (f"symoden-bench {c.get('symoden_bench')}, commit {c.get('git_commit')}"
            + (" (dirty tree)" if c.get("git_dirty") else ""))


def _counted(c: Counter) -> str:
    """'a (3 runs); b (1 run)', most runs first; '-' for none."""
    return "; ".join(f"{k} ({n} run{'s' if n > 1 else ''})" for k, n in c.most_common()) or "-"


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


def _stress(store: Path, records, out: Path) -> tuple[list, dict]:
    """The conditions' sections (`symoden_bench.stress`), the paper-settings store's seed-0 runs
    as the reference ordering where it is there."""
    from symoden_bench import stress
    if not stress.has_conditions(records):
        return [], {}
    from symoden_bench.closedloop.cells import REFERENCE_STORE, committed
    ref = committed(REFERENCE_STORE)
    reference = collect(ref) if (ref / "store.json").is_file() and \
        ref.resolve() != store.resolve() else None
    return stress.sections(records, out / "figures", reference)


def write(store, out_dir=None, force: bool = False, video: bool = True) -> Path:
    """Write the report of ``store`` into ``out_dir`` (default ``store/report``); returns it,
    with the control benchmark's cells where the store has any (`closedloop.page.sections`;
    ``video``: their video grids). A folder that holds anything but a report is refused, unless
    ``force``."""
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
    from symoden_bench.closedloop import page    # here, not at the top: it reads numpy
    cell_sections, cells = page.sections(store, out, video=video)
    cell_provs = cells.pop("_provenance", [])
    stress_sections, stressed = _stress(store, records, out)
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
    prov = next((p for p in provs + cell_provs if p), {})
    info = store_.info(store)

    # every number, machine-readable
    public = [{k: (str(v) if isinstance(v, Path) else v) for k, v in r.items()
               if not k.startswith("_")} for r in records]
    write_json(out / "results.json", _strict({"store": str(store), "sweeps": [
        {k: s[k] for k in ("preset", "source", "backend", "started")} for s in info.get("sweeps", [])],
        "runs": public, "groups": groups, "table": head, "tau": taus, "hnn": hnns,
        "control": controls, **({"control_cells": cells} if cells else {}),
        **({"conditions": stressed} if stressed else {}),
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
    n_cells = len(cells.get("cells", []))
    scoring = ("Errors are per-trajectory squared errors (summed over the trajectory's points "
               "and the observation's dimensions). *ours* is the mean over seeds of each seed's "
               "mean, +- the std over seeds where there are several (the per-trajectory stds are "
               "in results.json); *paper* the paper's mean; *ratio* ours / paper. The lowest "
               "error of each row is in bold.")
    intro = (f"Results store `{store}` (presets: {sweeps}): {len(records)} runs"
             + (f", {status_line}" if records else "")
             + (f"; {n_cells} control-benchmark cells" if cells else "") + "."
             + (" " + scoring if records else ""))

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
    run_rows = [[r["id"], r["status"], fmt_seconds(r["train_wall_s"], grouped=False),
                 fmt_seconds(r["wall_s"], grouped=False),
                 (r.get("_provenance") or {}).get("machine", {}).get("cpu") or "-",
                 r["device"] or "-",
                 r["threads"] or "-", r["updates"] or "-", _fmt(r["peak_rss_MiB"]),
                 r["reason"][:160]] for r in records]
    run_marks = [[None, None if r["status"] == "finished" else "bad"] + [None] * 8
                 for r in records]
    dep = prov.get("dependencies", {})
    machines = Counter(_machine(p["machine"]) for p in provs + cell_provs if p.get("machine"))
    commits = Counter(_commit(p["code"]) for p in provs + cell_provs if p.get("code"))
    from symoden_bench.closedloop import record    # here, not at the top: it imports torch
    c_headers = ["scenario", "controller from", "damping", "success", "time to target (s)",
                 "peak |u|", "effort", "video", "note"]
    c_rows = [[c["scenario"], c["run"], record.law_text(c), c.get("success"),
               _fmt(c.get("time_to_target_s")),
               _fmt(c.get("peak_abs_u")), _fmt(c.get("effort")), ", ".join(c["videos"]) or "-",
               c.get("error") or c.get("failure") or c.get("video_error") or ""] for c in controls]

    # the report as a list of sections, each rendered to Markdown and to HTML
    sections = [("h1", "symoden-bench report"), ("p", intro)]
    if head:
        sections += [("h2", "The appendix table, beside the paper's"),
                     ("table", appendix_table(head)),
                     ("p", "Settings behind each cell:"), ("ul", settings),
                     ("h2", "Energy error and training time per cell"),
                     ("p", "The energy error of each cell: along each unforced prediction "
                           "trajectory the largest |E(predicted state) - E(true state)| of the "
                           "task's analytic energy, mean over the trajectories and seeds. The "
                           "training time is one run's wall time (mean over seeds), on the "
                           "processor named, beside whatever else ran there: compare speeds in "
                           "the benchmarks, not here."),
                     ("table", energy_time_cells(head))]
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
    sections += stress_sections + cell_sections
    if records:
        sections += [("h2", "Figures"), *[("figure", (c, p)) for c, p in figures]]
        if not figures:
            sections.append(("p", "No finished runs to plot."))
        sections += [("h2", "Runs"), ("table", (run_headers, run_rows, run_marks))]
    sections += [("h2", "Provenance"),
                 ("p", f"Code: {_counted(commits)}. Machine of each record's last sitting: "
                       f"{_counted(machines)}. Dependencies (of the first run):"),
                 ("table", (["package", "version"], [[k, v] for k, v in dep.items()], None))]
    for name, text in (("report.md", to_markdown(sections, out)),
                       ("report.html", to_html(sections, store))):
        with atomic_path(out / name) as tmp:
            Path(tmp).write_text(text)
    return out
