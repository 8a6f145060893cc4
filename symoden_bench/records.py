"""The records of a results store that its report is made of: one per run folder (`collect`),
read through `symoden_bench.store`, and the groups of finished runs that differ only in the seed
(`aggregate`), in the report's order (`group_order`)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from symoden_bench import store as store_
from symoden_bench import tasks
from symoden_bench.data import SPLITS
from symoden_bench.runspec import is_cell, parse_run_id

FAMILY_ORDER = ("naive", "geometric", "unstructured", "symoden", "hnn")
"""The families in the order of the paper's tables; others follow, by name."""


def collect(store) -> list[dict]:
    """One record per run folder of the store: its settings, status and scores. A run without
    result.json (running, or interrupted) is listed as ``unfinished``, never scored; one whose
    spec.json is not its folder's run as ``mismatched``, one with a damaged file as ``damaged``
    (`symoden_bench.store.read_run`)."""
    store = store_.open_store(store, create=False)
    records = []
    for d in store_.run_dirs(store):
        if is_cell(store_.read_json(d / "spec.json")):      # a control cell: its own section
            continue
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
            elif _undamped(rec["task"]):
                # the same number there: the truth keeps E(0) (to ground_truth_max, <= 1.3e-5
                # in the paper store), and every prediction starts at the true state
                rec["energy_error_mean"] = rec["energy_drift_mean"]
            if "learned" in m:
                for k in ("beta", "M_inv_rel_error", "V_rel_error", "g_rel_error"):
                    rec[k] = m["learned"][k]
            rec["_metrics"] = m          # read once; the figures use it
        records.append(rec)
    present = {r["id"] for r in records}
    for run_id in store_.listed_runs(store):
        if run_id not in present and (missing := _missing(run_id)):
            records.append(missing)
    return records


def _missing(run_id: str) -> dict | None:
    """The record of a run a sweep listed that has no folder, from its id
    (`symoden_bench.runspec.parse_run_id`); None for a control cell's id (the control section
    reports its cells)."""
    try:
        named = parse_run_id(run_id)
    except ValueError:
        return None
    return {"id": run_id, "task": named["task"], "family": named["model"], "external": False,
            "n_train": named["n_train"], "tau": named["tau"], "seed": named["seed"],
            "epochs": None,
            "status": "missing", "reason": "listed by a sweep, no folder", "wall_s": None,
            "peak_rss_MiB": None, "train_wall_s": None, "updates": None, "n_params": None,
            "device": None, "threads": None}


def _undamped(task) -> bool:
    try:
        return tasks.get(task).damping is None
    except (KeyError, ValueError, TypeError):                  # not a task of this version
        return False


def _mean(values) -> float | None:
    """The mean of ``values``, None where any is None (or there are none)."""
    values = list(values)
    return float(np.mean(values)) if values and None not in values else None


def aggregate(records: list[dict]) -> list[dict]:
    """Groups of finished runs that differ only in the seed: mean and std over seeds of each
    split's mean error, and the mean per-trajectory std; the mean over seeds of the energy error
    along the unforced predictions (``energy_error_mean``, J) and of the training wall time
    (``train_wall_s``), and the processors the runs last ran on (``machines``)."""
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
        g["energy_error_mean"] = _mean(r.get("energy_error_mean") for r in rs)
        g["train_wall_s"] = _mean(r["train_wall_s"] for r in rs)
        g["machines"] = sorted({(r.get("_provenance") or {}).get("machine", {}).get("cpu") or "-"
                                for r in rs})
        out.append(g)
    return sorted(out, key=group_order)


def group_order(g):
    """The sort key of a group (or a record): its task in the paper's order, family in
    `FAMILY_ORDER`, then size, horizon and epochs."""
    fam = FAMILY_ORDER.index(g["family"]) if g["family"] in FAMILY_ORDER else len(FAMILY_ORDER)
    known = tasks.names(ablations=True)
    return (known.index(g["task"]) if g["task"] in known else 99, fam,
            g["family"], g["n_train"], g["tau"] or 0, g["epochs"] or 0)
