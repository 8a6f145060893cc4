"""Print the task 2 tables of docs/models.md (per seed, then per family) from the runs at the
paper's settings in docs/results/archive/paper-t2-FAMILY-sSEED/, this script's folder (other
folders, e.g. a variant's, are left out):

    python docs/results/archive/task2_table.py

Paste the output over those two tables when a run is added."""

import json
import re
import statistics
from pathlib import Path

# the paper's appendix table, task 2: train / test / prediction (docs/paper.md)
PAPER = {"symoden": "0.067 / 0.052 / 0.20", "unstructured": "1.76 / 1.41 / 3.69",
         "geometric": "0.59 / 0.49 / 14.31", "naive": "2.31 / 2.18 / 317.21"}
LABEL = {"symoden": "SymODEN", "unstructured": "unstructured", "geometric": "geometric",
         "naive": "naive"}


def runs(root: Path) -> dict:
    """family -> [(seed, train, test, prediction, unseen ICs, wall s)] of root's paper-t2 runs."""
    out = {k: [] for k in PAPER}
    for d in sorted(root.iterdir()):
        m = re.fullmatch(r"paper-t2-(\w+)-s(\d+)", d.name)
        if not m or m[1] not in out:
            continue
        e = json.loads((d / "metrics.json").read_text())
        status = d / "status.json"   # symoden-s0 predates status.json: its history has the time
        wall = (json.loads(status.read_text())["wall_s"] if status.exists()
                else json.loads((d / "history.json").read_text())["wall_s"][-1])
        out[m[1]].append((int(m[2]), e["train"]["mean"], e["test"]["mean"],
                          e["prediction"]["mean"], e["prediction_unseen"]["mean"], wall))
    return out


def main() -> None:
    def g(x):
        return f"{x:.3g}"
    by_family = runs(Path(__file__).resolve().parent)
    print("| family | seed | train | test | prediction | unseen ICs | wall (s) | "
          "the paper (train / test / prediction) |")
    print("|---|---|---|---|---|---|---|---|")
    for fam, rs in by_family.items():
        for i, (seed, tr, te, pr, un, wall) in enumerate(sorted(rs)):
            print(f"| {LABEL[fam]} | {seed} | {g(tr)} | {g(te)} | {g(pr)} | {g(un)} | {wall:.0f} "
                  f"| {PAPER[fam] if i == 0 else ''} |")
    print()
    print("| family | seeds | mean train | mean test | mean prediction | median prediction |")
    print("|---|---|---|---|---|---|")
    for fam, rs in by_family.items():
        tr, te, pr = ([r[k] for r in rs] for k in (1, 2, 3))
        print(f"| {LABEL[fam]} | {len(rs)} | {g(statistics.mean(tr))} | {g(statistics.mean(te))} "
              f"| {g(statistics.mean(pr))} | {g(statistics.median(pr))} |")


if __name__ == "__main__":
    main()
