"""The benchmark report of a results store: the appendix table beside the paper's numbers, the
time-horizon table, figures, every run's status, wall time and device, and the versions of every
dependency. Writes ``report.md``, a self-contained ``report.html`` (figures inlined),
``results.csv`` and ``results.json`` (every number), and ``figures/*.png``.

    >>> from symoden_bench import report
    >>> report.write("results/quick")           # -> results/quick/report/

Seeds: a cell is the mean over seeds of the per-seed mean error, "+-" the std over seeds (with
one seed: the per-trajectory std, in brackets); it is marked worse when that mean exceeds the
paper's mean.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
import os
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from symoden_bench import paper, plots, runner, tasks

SPLITS = ("train", "test", "prediction")
_FAMILY_ORDER = ("naive", "geometric", "unstructured", "symoden", "hnn")


def _read(path: Path):
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def collect(store) -> list[dict]:
    """One record per run folder of the store: its settings, status and scores. A run without
    result.json (running, or interrupted) is listed as ``unfinished``, never scored."""
    store = runner.open_store(store, create=False)
    records = []
    for d in sorted((store / "runs").iterdir()):
        if not d.is_dir():
            continue
        spec = _read(d / "spec.json") or {}
        result = _read(d / "result.json")
        cfg = spec.get("config", {})
        external = spec.get("external")
        rec = {"id": d.name, "task": cfg.get("task") or (external or {}).get("task"),
               "family": cfg.get("model") or (external or {}).get("name"),
               "external": bool(external), "n_train": cfg.get("n_train", 64),
               "tau": cfg.get("tau"), "seed": cfg.get("seed", 0), "epochs": cfg.get("epochs"),
               "status": result["status"] if result else "unfinished",
               "reason": (result or {}).get("reason", ""),
               "wall_s": (result or {}).get("wall_s"),
               "peak_rss_MiB": (result or {}).get("peak_rss_MiB"),
               "train_wall_s": (result or {}).get("train_wall_s")}
        meta = _read(d / "config.json") or {}
        rec.update(updates=meta.get("updates"), n_params=meta.get("n_params"),
                   device=meta.get("device"), threads=meta.get("threads"))
        m = _read(d / "metrics.json") if rec["status"] == "finished" else None
        if m:
            for s in SPLITS:
                rec[f"{s}_mean"], rec[f"{s}_std"] = m[s]["mean"], m[s]["std"]
            if "prediction_unseen" in m:
                rec["prediction_unseen_mean"] = m["prediction_unseen"]["mean"]
            for k, v in m.get("controls_unseen", {}).items():
                rec[f"controls_{k}_mean"] = v["mean"]
            rec["energy_drift_mean"] = m["energy_drift_unforced"]["mean"]
            if "learned" in m:
                for k in ("beta", "M_inv_rel_error", "V_rel_error", "g_rel_error"):
                    rec[k] = m["learned"][k]
            rec["_metrics"] = d / "metrics.json"
        records.append(rec)
    return records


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


def _cell(g: dict, split: str) -> str:
    seed_std = g[f"{split}_seed_std"]
    spread = f" +- {_fmt(seed_std)}" if seed_std is not None else ""
    return f"{_fmt(g[f'{split}_mean'])}{spread} [{_fmt(g[f'{split}_traj_std'])}]"


def headline(groups: list[dict]) -> list[dict]:
    """The appendix table: per task, split and family, our cell, the paper's and whether ours is
    worse. Per task and family the group at the paper's settings (64, tau 3) if there is one,
    else the one with the largest budget."""
    chosen = {}
    for g in groups:
        if g["task"] not in tasks.names():          # the ablations have tables of their own
            continue
        key = (g["task"], g["family"])
        best = chosen.get(key)
        score = ((g["n_train"], g["tau"]) == (64, 3), g["updates"] or 0, len(g["seeds"]))
        if best is None or score > best[0]:
            chosen[key] = (score, g)
    rows = []
    for (task, family), (_, g) in sorted(chosen.items(), key=lambda kv: _group_order(kv[1][1])):
        pt = tasks.get(task).paper_task if task in tasks.names() else None   # not ablations
        for s in SPLITS:
            ref = paper.table_entry(pt, family, s) if pt else None
            rows.append({"task": task, "paper_task": pt, "family": family, "split": s,
                         "n_train": g["n_train"], "tau": g["tau"], "updates": g["updates"],
                         "seeds": len(g["seeds"]), "n_params": g["n_params"],
                         "mean": g[f"{s}_mean"], "seed_std": g[f"{s}_seed_std"],
                         "traj_std": g[f"{s}_traj_std"], "cell": _cell(g, s),
                         "paper": f"{ref[0]:g} +- {ref[1]:g}" if ref else "-",
                         "worse": bool(ref and g[f"{s}_mean"] > ref[0])})
    return rows


def tau_table(groups: list[dict]) -> list[dict]:
    """Task 2 SymODEN against tau, beside the paper's (only with more than one tau)."""
    gs = [g for g in groups if g["task"] == "pendulum-embed" and g["family"] == "symoden"]
    if len({g["tau"] for g in gs}) < 2:
        return []
    rows = []
    for g in sorted(gs, key=lambda g: g["tau"]):
        row = {"tau": g["tau"], "n_train": g["n_train"], "updates": g["updates"]}
        for s in SPLITS:
            row[s] = _cell(g, s)
            if g["tau"] in paper.TAU["tau"]:
                row[f"paper_{s}"] = paper.TAU[s][paper.TAU["tau"].index(g["tau"])]
                row[f"{s}_worse"] = g[f"{s}_mean"] > row[f"paper_{s}"]
        rows.append(row)
    return rows


def hnn_table(groups: list[dict]) -> list[dict]:
    """Appendix D: train and prediction error per family on annulus and rectangle data, beside
    the paper's (only where the store has runs of those tasks)."""
    rows = []
    families = sorted({g["family"] for g in groups if g["task"] in paper.HNN_TASKS.values()},
                      key=lambda f: _FAMILY_ORDER.index(f) if f in _FAMILY_ORDER else 99)
    for family in families:
        row = {"family": family}
        for kind, task in paper.HNN_TASKS.items():
            g = max((g for g in groups if g["task"] == task and g["family"] == family),
                    key=lambda g: (g["updates"] or 0), default=None)
            ref = paper.HNN_ABLATION[kind].get(family)
            for k, s in enumerate(("train", "prediction")):
                cell = _cell(g, s) if g else "-"
                if ref:
                    cell += f" / paper {ref[k]:g}" + (" (worse)" if g and g[f"{s}_mean"] > ref[k]
                                                      else "")
                row[f"{kind}_{s}"] = cell
        rows.append(row)
    return rows


def control_results(store: Path, records: list[dict]) -> list[dict]:
    """The closed-loop control results (``control-SCENARIO.json``, written by ``symoden-bench
    control --run`` or a preset's [control]), their plots and videos (``*.mp4``, ``*.gif``)
    found in the store's run folders."""
    out = []
    for r in records:
        d = store / "runs" / r["id"]
        for f in sorted(d.glob("control-*.json")):
            res = _read(f) or {}
            scenario = f.stem[len("control-"):]
            videos = sorted(p for p in d.iterdir()
                            if p.suffix in (".mp4", ".gif") and p.stem == scenario)
            plot = d / f"control-{scenario}.png"
            out.append({"run": r["id"], "scenario": scenario, **res,
                        "videos": [str(v.relative_to(store)) for v in videos],
                        "plot": str(plot.relative_to(store)) if plot.exists() else None})
    return out


def _table_md(headers, rows) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _table_html(headers, rows, worse=None) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = []
    for i, r in enumerate(rows):
        cls = [c for c in (worse[i] if worse else [False] * len(r))]
        tds = "".join(f"<td{' class=worse' if w else ''}>{html.escape(str(c))}</td>"
                      for c, w in zip(r, cls))
        body.append(f"<tr>{tds}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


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
            by_task[row["task"]][row["family"]] = json.loads(rec["_metrics"].read_text())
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


def write(store, out_dir=None) -> Path:
    """Write the report of ``store`` into ``out_dir`` (default ``store/report``); returns it."""
    store = runner.open_store(store, create=False)
    out = Path(out_dir) if out_dir else store / "report"
    out.mkdir(parents=True, exist_ok=True)
    records = collect(store)
    groups = aggregate(records)
    head = headline(groups)
    taus = tau_table(groups)
    hnns = hnn_table(groups)
    controls = control_results(store, records)
    figures = _figures(records, groups, out / "figures")
    prov = next((_read(store / "runs" / r["id"] / "provenance.json") for r in records
                 if (store / "runs" / r["id"] / "provenance.json").exists()), None) or {}
    info = _read(store / "store.json") or {}

    # every number, machine-readable
    public = [{k: (str(v) if isinstance(v, Path) else v) for k, v in r.items()
               if not k.startswith("_")} for r in records]
    from symoden_bench.train import write_json
    write_json(out / "results.json", {"store": str(store), "sweeps": [
        {k: s[k] for k in ("preset", "source", "backend", "started")} for s in info.get("sweeps", [])],
        "runs": public, "groups": groups, "table": head, "tau": taus, "hnn": hnns,
        "control": controls,
        "provenance": prov})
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
             f"Errors are per-trajectory squared errors; a cell is the mean over seeds of each "
             f"seed's mean, +- the std over seeds where there are several, [the mean "
             f"per-trajectory std]. **worse**: our mean exceeds the paper's.")

    families = [f for f in _FAMILY_ORDER if any(r["family"] == f for r in head)]
    families += sorted({r["family"] for r in head} - set(families))
    t_headers = ["task", "split", *families]
    t_rows, t_worse, settings = [], [], []
    for task in dict.fromkeys(r["task"] for r in head):
        for s_ in SPLITS:
            cells = {r["family"]: r for r in head if r["task"] == task and r["split"] == s_}
            t_rows.append([task, s_, *[
                (cells[f]["cell"] + ("" if cells[f]["paper"] == "-" else
                                     f" / paper {cells[f]['paper']}")
                 + (" (worse)" if cells[f]["worse"] else "")) if f in cells else "-"
                for f in families]])
            t_worse.append([False, False, *[f in cells and cells[f]["worse"] for f in families]])
        rs = [r for r in head if r["task"] == task and r["split"] == "train"]
        settings.append(f"{task}: " + "; ".join(
            f"{r['family']} n_train {r['n_train']}, tau {r['tau']}, {r['updates']} updates, "
            f"{r['seeds']} seed(s), {r['n_params']} parameters" for r in rs))
    run_headers = ["run", "status", "wall time (s)", "device", "threads", "updates",
                   "peak memory (MiB)", "reason"]
    run_rows = [[r["id"], r["status"], _fmt(r["wall_s"]), r["device"] or "-", r["threads"] or "-",
                 r["updates"] or "-", _fmt(r["peak_rss_MiB"]), r["reason"][:160]]
                for r in records]
    run_bad = [[False, r["status"] != "finished"] + [False] * 6 for r in records]
    dep = prov.get("dependencies", {})
    dep_rows = [[k, v] for k, v in dep.items()]
    mach = prov.get("machine", {})
    code = prov.get("code", {})
    tau_headers = ["tau", "n_train", "updates", *[f"{s} (ours)" for s in SPLITS],
                   *[f"{s} (paper)" for s in SPLITS]]
    tau_rows = [[r["tau"], r["n_train"], r["updates"], *[r[s] for s in SPLITS],
                 *[r.get(f"paper_{s}", "-") for s in SPLITS]] for r in taus]

    hnn_headers = ["family", "annulus: train", "annulus: prediction", "rectangle: train",
                   "rectangle: prediction"]
    hnn_rows = [[r["family"], r["annulus_train"], r["annulus_prediction"], r["rectangle_train"],
                 r["rectangle_prediction"]] for r in hnns]
    hnn_worse = [[False] + ["(worse)" in c for c in r[1:]] for r in hnn_rows]
    from symoden_bench import control    # here, not at the top: it imports torch
    c_headers = ["scenario", "controller from", "damping", "success", "time to target (s)",
                 "peak |u|", "effort", "video", "note"]
    c_rows = [[c["scenario"], c["run"], control.damping_text(c), c.get("success"),
               _fmt(c.get("time_to_target_s")),
               _fmt(c.get("peak_abs_u")), _fmt(c.get("effort")), ", ".join(c["videos"]) or "-",
               c.get("error") or c.get("video_error") or ""] for c in controls]
    md = ["# symoden-bench report", "", intro, "",
          "## The appendix table, beside the paper's", "", _table_md(t_headers, t_rows), "",
          "Settings behind each cell:", "", *[f"- {x}" for x in settings], ""]
    if taus:
        md += ["## Time horizon (task 2, SymODEN)", "", _table_md(tau_headers, tau_rows), ""]
    if hnns:
        md += ["## HNN ablation (appendix D: unforced pendulum, 45 points, prediction over 90)",
               "", _table_md(hnn_headers, hnn_rows), ""]
    if controls:
        md += ["## Control from learned models (in the MuJoCo loop)", "",
               _table_md(c_headers, c_rows), ""]
        md += [f"![{c['scenario']}]({os.path.relpath(store / c['plot'], out)})\n\n"
               f"*{c['scenario']}: {c['run']}*\n" for c in controls if c.get("plot")]
    md += ["## Figures", ""]
    md += [f"![{c}](figures/{p.name})\n\n*{c}*\n" for c, p in figures]
    md += ["## Runs", "", _table_md(run_headers, run_rows), "",
           "## Provenance", "",
           f"Code: symoden-bench {code.get('symoden_bench')}, commit {code.get('git_commit')}"
           f"{' (dirty tree)' if code.get('git_dirty') else ''}. Machine: {mach.get('cpu')}, "
           f"{mach.get('cores')} cores, {mach.get('platform')}.", "",
           _table_md(["package", "version"], dep_rows), ""]
    (out / "report.md").write_text("\n".join(md))

    def img(p: Path) -> str:
        return "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode()
    figs_html = "".join(f'<figure><img src="{img(p)}" alt="{html.escape(c)}">'
                        f"<figcaption>{html.escape(c)}</figcaption></figure>" for c, p in figures)
    intro_html = re.sub(r"`([^`]*)`", r"<code>\1</code>",
                        html.escape(intro).replace("**worse**", "<b>worse</b>"))
    body = [f"<h1>symoden-bench report</h1><p>{intro_html}</p>",
            "<h2>The appendix table, beside the paper's</h2>",
            _table_html(t_headers, t_rows, t_worse),
            "<p>Settings behind each cell:</p><ul>"
            + "".join(f"<li>{html.escape(x)}</li>" for x in settings) + "</ul>"]
    if taus:
        body += ["<h2>Time horizon (task 2, SymODEN)</h2>", _table_html(tau_headers, tau_rows)]
    if hnns:
        body += ["<h2>HNN ablation (appendix D)</h2>",
                 _table_html(hnn_headers, hnn_rows, hnn_worse)]
    if controls:
        def video(rel: str) -> str:
            p = store / rel
            kind = "video/mp4" if p.suffix == ".mp4" else "image/gif"
            data = "data:" + kind + ";base64," + base64.b64encode(p.read_bytes()).decode()
            if p.suffix == ".gif":
                return f'<img src="{data}" alt="{html.escape(rel)}">'
            return (f'<video controls muted loop src="{data}" title="{html.escape(rel)}">'
                    "</video>")
        body += ["<h2>Control from learned models (in the MuJoCo loop)</h2>",
                 _table_html(c_headers, c_rows),
                 "".join(f"<figure>{video(v)}<figcaption>{html.escape(c['scenario'])}: "
                         f"{html.escape(c['run'])}</figcaption></figure>"
                         for c in controls for v in c["videos"]),
                 "".join(f'<figure><img src="{img(store / c["plot"])}" '
                         f'alt="{html.escape(c["scenario"])}"><figcaption>'
                         f'{html.escape(c["scenario"])}: {html.escape(c["run"])}</figcaption>'
                         "</figure>" for c in controls if c.get("plot"))]
    body += ["<h2>Figures</h2>", figs_html or "<p>No finished runs to plot.</p>",
             "<h2>Runs</h2>", _table_html(run_headers, run_rows, run_bad),
             "<h2>Provenance</h2>",
             f"<p>Code: symoden-bench {html.escape(str(code.get('symoden_bench')))}, commit "
             f"{html.escape(str(code.get('git_commit')))}. Machine: "
             f"{html.escape(str(mach.get('cpu')))}, {mach.get('cores')} cores.</p>",
             _table_html(["package", "version"], dep_rows)]
    page = ("<!doctype html><html lang=en><head><meta charset=utf-8>"
            "<title>symoden-bench report</title><style>"
            "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
            "table{border-collapse:collapse;font-size:13px;margin:1em 0}"
            "td,th{border:1px solid #ccc;padding:3px 6px;text-align:left}"
            "td.worse{background:#fde2e1}figure{margin:1em 0}img,video{max-width:100%}"
            "figcaption{font-size:13px;color:#444}</style></head><body>"
            + "".join(body) + "</body></html>")
    (out / "report.html").write_text(page)
    return out
