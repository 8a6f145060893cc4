"""The stress benchmark's part of a store's report: the families under the conditions of
`symoden_bench.tasks` (noise, friction), with their seeds.

- `spread`: per (task, condition, family, split), the mean, minimum and maximum over seeds of
  each seed's mean error;
- `best_table`: per condition and task, the best family and whether its lead exceeds the seeds'
  spread (its worst seed below the runner-up's best);
- `orderings`: per task, the clean condition's ordering of the families beside the ordering at
  the paper's settings (another store), with Kendall's tau over the families both hold;
- `figure`: per task, test and prediction error against condition, one line per family, the
  band spanning the seeds' minimum to maximum.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from symoden_bench import tasks

CLEAN = "clean"
SPLITS = ("test", "prediction")


def split_task(name: str) -> tuple[str, str]:
    """(base task, condition) of a task name: ``cartpole+noise1pct`` -> (cartpole, noise1pct);
    a task without one is ``clean``."""
    base, _, condition = name.partition("+")
    return base, condition or CLEAN


def condition_order() -> tuple[str, ...]:
    return (CLEAN, *tasks.conditions())


def has_conditions(records) -> bool:
    """Whether a store's records (`symoden_bench.records.collect`) hold a condition's run."""
    return any("+" in (r.get("task") or "") for r in records)


def spread(records) -> dict:
    """(task, condition, family, split) -> {"mean", "min", "max", "seeds"} over the finished
    runs' seeds, of each seed's mean per-trajectory error."""
    values = defaultdict(list)
    for r in records:
        if r.get("status") != "finished" or r.get("external"):
            continue
        base, condition = split_task(r["task"])
        for split in SPLITS:
            v = r.get(f"{split}_mean")
            if v is not None and math.isfinite(v):
                values[base, condition, r["family"], split].append(v)
    return {k: {"mean": float(np.mean(v)), "min": float(np.min(v)), "max": float(np.max(v)),
                "seeds": len(v)} for k, v in values.items()}


def best_table(s: dict, split: str = "test") -> list[dict]:
    """Per (condition, task): the best family by mean error over seeds, the runner-up, and
    ``clear``: whether the best one's worst seed is below the runner-up's best seed (its lead
    exceeds the spread)."""
    out = []
    keys = sorted({(c, t) for t, c, _, sp in s if sp == split},
                  key=lambda k: (condition_order().index(k[0]) if k[0] in condition_order()
                                 else 99, k[1]))
    for condition, task in keys:
        fams = sorted(((f, v) for (t, c, f, sp), v in s.items()
                       if (t, c, sp) == (task, condition, split)), key=lambda fv: fv[1]["mean"])
        if not fams:
            continue
        (best, b), second = fams[0], (fams[1] if len(fams) > 1 else (None, None))
        out.append({"condition": condition, "task": task, "split": split, "best": best,
                    "best_mean": b["mean"], "best_range": [b["min"], b["max"]],
                    "runner_up": second[0],
                    "runner_up_mean": None if second[1] is None else second[1]["mean"],
                    "runner_up_range": None if second[1] is None else
                    [second[1]["min"], second[1]["max"]],
                    "seeds": b["seeds"],
                    "clear": second[1] is not None and b["max"] < second[1]["min"]})
    return out


def kendall_tau(a: list[str], b: list[str]) -> float | None:
    """Kendall's tau (tau-b, scipy's) between two orderings (best first) of the same names; None
    with fewer than two names in common."""
    from scipy.stats import kendalltau
    common = [x for x in a if x in b]
    if len(common) < 2:
        return None
    return float(kendalltau([a.index(x) for x in common], [b.index(x) for x in common]).statistic)


def orderings(s: dict, reference: list[dict] | None, split: str = "test") -> list[dict]:
    """Per task: the families of the clean condition in order of mean error (best first), the
    same families' order in ``reference`` (the paper-settings store's records: its seed-0 runs),
    and Kendall's tau between the two over the families both hold."""
    ref = defaultdict(dict)
    for r in reference or ():
        if r.get("status") == "finished" and r.get("seed") == 0 and "+" not in r["task"] \
                and r.get(f"{split}_mean") is not None and not r.get("external"):
            ref[r["task"]][r["family"]] = r[f"{split}_mean"]
    out = []
    for task in sorted({t for t, c, _, sp in s if c == CLEAN and sp == split}):
        ours = sorted((f for (t, c, f, sp) in s if (t, c, sp) == (task, CLEAN, split)),
                      key=lambda f: s[task, CLEAN, f, split]["mean"])
        theirs = sorted((f for f in ref.get(task, {}) if f in ours), key=ref[task].get)
        out.append({"task": task, "split": split, "stress": ours, "paper_settings": theirs,
                    "kendall_tau": kendall_tau(ours, theirs)})
    return out


def figure(s: dict, path) -> Path:
    """Per task a row, test and prediction error (log) against condition, one line per family,
    the band spanning the seeds' minimum to maximum."""
    from symoden_bench.plots import _pyplot
    plt = _pyplot()
    task_names = sorted({t for t, *_ in s})
    conds = [c for c in condition_order() if any(k[1] == c for k in s)]
    families = sorted({f for _, _, f, _ in s})
    fig, axes = plt.subplots(len(task_names), len(SPLITS), squeeze=False, sharex=True,
                             figsize=(10, 2.8 * len(task_names)), constrained_layout=True)
    x = np.arange(len(conds))
    for i, task in enumerate(task_names):
        for j, split in enumerate(SPLITS):
            ax = axes[i, j]
            for k, fam in enumerate(families):
                got = [s.get((task, c, fam, split)) for c in conds]
                if not any(got):
                    continue
                mean = np.array([g["mean"] if g else np.nan for g in got])
                lo = np.array([g["min"] if g else np.nan for g in got])
                hi = np.array([g["max"] if g else np.nan for g in got])
                ax.plot(x, mean, "o-", color=f"C{k}", lw=1.2, ms=3, label=fam)
                ax.fill_between(x, lo, hi, color=f"C{k}", alpha=0.15, lw=0)
            ax.set_yscale("log")
            ax.set_title(f"{task}: {split} error", fontsize=9)
            ax.set_xticks(x, conds, fontsize=7, rotation=20)
    axes[0, -1].legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1, 1))
    from symoden_bench._io import atomic_path
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def sections(records, out, reference_records=None) -> tuple[list, dict]:
    """The report's stress sections (none without a condition's run) and what results.json
    keeps: the spread, the best-under-condition tables and the orderings."""
    if not has_conditions(records):
        return [], {}
    s = spread(records)
    best = {split: best_table(s, split) for split in SPLITS}
    orders = orderings(s, reference_records)
    parts = [("h2", "Conditions: noise and friction, with seeds"),
             ("p", "Each entry: the mean over seeds of each seed's mean per-trajectory error, "
                   "[min, max] over the seeds. A lead is clear when the best family's worst "
                   "seed is below the runner-up's best seed.")]
    for split in SPLITS:
        rows = [[b["condition"], b["task"], b["best"],
                 f"{_fmt(b['best_mean'])} [{_fmt(b['best_range'][0])}, "
                 f"{_fmt(b['best_range'][1])}]", b["runner_up"] or "-",
                 "-" if b["runner_up_mean"] is None else
                 f"{_fmt(b['runner_up_mean'])} [{_fmt(b['runner_up_range'][0])}, "
                 f"{_fmt(b['runner_up_range'][1])}]", b["seeds"],
                 "yes" if b["clear"] else "no"] for b in best[split]]
        parts += [("p", f"Best family per condition, {split} error:"),
                  ("table", (["condition", "task", "best", f"its {split} error",
                              "runner-up", f"its {split} error", "seeds", "lead > spread"],
                             rows, None))]
    if orders:
        parts += [("p", "The clean condition at this budget against the paper's settings "
                        "(the paper-settings store's seed-0 runs), test error, best first; "
                        "Kendall's tau over the families both hold:"),
                  ("table", (["task", "this store", "paper settings", "Kendall's tau"],
                             [[o["task"], " < ".join(o["stress"]),
                               " < ".join(o["paper_settings"]) or "-", _fmt(o["kendall_tau"])]
                              for o in orders], None))]
    Path(out).mkdir(parents=True, exist_ok=True)
    parts.append(("figure", ("Error against condition per task, one line per family, the band "
                             "spanning the seeds", figure(s, Path(out) / "conditions.png"))))
    data = {"spread": [{"task": k[0], "condition": k[1], "family": k[2], "split": k[3], **v}
                       for k, v in sorted(s.items())],
            "best": best, "orderings": orders}
    return parts, data
