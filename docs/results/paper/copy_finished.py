"""Copy the finished runs of an in-progress results store into a committed one, without
checkpoints, and rewrite the committed store's report.

    python docs/results/paper/copy_finished.py /root/campaign/stores/paper docs/results/paper
    python docs/results/paper/copy_finished.py --without-models /root/campaign/stores/stress docs/results/stress

The campaign trains into a store outside the work tree (its checkpoints resume there); this
copies every run whose result.json is finished or diverged, leaving out checkpoint.pt and the
lock, and adds the source's sweeps to the target's store.json. Runs already in the target keep their files and gain those the
source wrote later (a preset's control stage runs after the sweep's last training). With
``--without-models`` the copies leave out model.pt, their result.json keeping its SHA-256
(`symoden_bench.store.leave_out_model`): the stress store's 390 models would be 0.8 GiB.
"""

import argparse
import shutil
from pathlib import Path

from symoden_bench import report, store

SKIP = ("checkpoint.pt",)


def copy_finished(src: Path, dst: Path, models: bool = True) -> list[str]:
    copied = []
    (dst / "runs").mkdir(parents=True, exist_ok=True)
    for d in sorted((src / "runs").iterdir()):
        if (store.read_json(d / "result.json") or {}).get("status") not in store.TERMINAL:
            continue
        target = dst / "runs" / d.name
        if not target.exists():
            tmp = dst / "runs" / f".{d.name}.partial"
            shutil.copytree(d, tmp, ignore=shutil.ignore_patterns(*SKIP), dirs_exist_ok=True)
            if not models:
                store.leave_out_model(tmp)
            tmp.rename(target)
            copied.append(d.name)
        else:        # files written after the run finished: the sweep's control stage
            left_out = ("model.pt",) if "model_left_out" in (store.read_json(
                target / "result.json") or {}) else ()
            for f in sorted(d.iterdir()):
                if f.is_file() and f.name not in (*SKIP, *left_out) and \
                        not (target / f.name).exists():
                    shutil.copy2(f, target / f.name)
                    copied.append(f"{d.name}/{f.name}")
    merge_sweeps(src, dst)
    return copied


def merge_sweeps(src: Path, dst: Path) -> None:
    """dst's store.json with src's sweeps after its own (a campaign in a store of its own, such
    as the new families' cells of the paper store, joins the committed store's sweeps)."""
    theirs = store.read_json(src / "store.json")
    ours = store.read_json(dst / "store.json") or {**theirs, "sweeps": []}
    ours["sweeps"] += [s for s in theirs["sweeps"] if s not in ours["sweeps"]]
    store.write_json(dst / "store.json", ours)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("src", type=Path, help="the campaign's store")
    parser.add_argument("dst", type=Path, help="the committed store")
    parser.add_argument("--without-models", action="store_true",
                        help="leave model.pt out of the copies (result.json keeps its SHA-256)")
    args = parser.parse_args()
    for name in copy_finished(args.src, args.dst, models=not args.without_models):
        print("copied", name)
    print("report:", report.write(args.dst))
