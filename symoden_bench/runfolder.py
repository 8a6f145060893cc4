"""A run folder, in a results store or not: the marker that makes a folder one, the files of a
run (`RUN_FILES`, and `RESUME_FILES`, those a resumed run keeps), training's ``status.json``, and
claiming a folder for a new run (`claim_run_folder`, for ``symoden-bench train``). Without torch.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from symoden_bench._io import read_json, write_json
from symoden_bench.runspec import TrainConfig

MARKER = ".symoden-run"
"""The file that makes a folder a run folder: written by `symoden_bench.train` before any file of
the run, and by nothing else; a folder without it is never emptied."""

RUN_FILES = ("config.json", "history.json", "status.json", "model.pt", "checkpoint.pt",
             "checkpoint-damaged.pt", "metrics.json", "evaluation.png")
"""The files `symoden_bench.train` and its evaluation write into a run folder; with
`is_run_file`, the control results (``control-*.json``, ``control-*.png``, ``*.mp4``) too."""

RESUME_FILES = ("checkpoint.pt", "history.json")
"""The files of an unfinished run that are kept when it is resumed (the training state and the
history up to it); every other file of the run is written again."""


def mark_run_folder(run_dir) -> None:
    """Create ``run_dir`` if need be and mark it as a run folder (`MARKER`)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / MARKER).exists():
        (run_dir / MARKER).write_text("a run folder of symoden-bench: its run files may be "
                                      "replaced by symoden-bench train --force\n")


def is_run_folder(run_dir) -> bool:
    """Whether symoden-bench wrote ``run_dir``: it has the `MARKER`, or (a run folder of the
    versions before the marker) a ``config.json`` or ``spec.json`` with a ``result.json`` or
    ``status.json``."""
    d = Path(run_dir)
    if (d / MARKER).is_file():
        return True
    return any((d / a).is_file() for a in ("config.json", "spec.json")) and \
        any((d / b).is_file() for b in ("result.json", "status.json"))


def is_run_file(name: str) -> bool:
    """Whether a file of this name in a run folder belongs to the run (see `RUN_FILES`; hidden
    ``.NAME-*`` files are the temporaries of atomic writes cut short)."""
    if name.startswith("."):
        return name == MARKER or name.endswith((".json", ".pt", ".png", ".mp4", ".gif"))
    if name.startswith(("metrics-", "evaluation-")):      # `evaluate` beside the record
        return name.endswith((".json", ".png"))
    return name in RUN_FILES or name.endswith(".mp4") or (
        name.startswith("control-") and name.endswith((".json", ".png")))


def write_status(run_dir, status: str, **info) -> None:
    """Write training's state of the run in ``run_dir`` (``status.json``): ``running``,
    ``finished`` or ``diverged``, with ``info`` (epoch, losses, reason)."""
    write_json(Path(run_dir) / "status.json", {"status": status, **info})


def training_status(run_dir) -> str | None:
    """The status in the run folder's ``status.json``, or None where it has none readable."""
    state = read_json(Path(run_dir) / "status.json")
    return state.get("status") if isinstance(state, dict) else None


def claim_run_folder(out, c, *, resume: bool, force: bool) -> str | None:
    """Make ``out`` ready for a run of config ``c``, so that no folder ever holds files of two
    runs: a new or empty folder is used as it is; a run of another config, or a finished run of
    this one, is replaced only with ``force`` (its files removed first); a folder that is not a
    run folder is refused. With ``resume``, an unfinished run of this config keeps its checkpoint;
    a finished one is left as it is, and the line saying so is returned."""
    out = Path(out)
    if not out.exists() or not any(out.iterdir()):
        return None
    if not is_run_folder(out):
        raise ValueError(f"{out} exists and is not a run folder (symoden-bench did not write "
                         f"it: no {MARKER}); choose a new or empty folder")
    try:
        meta = json.loads((out / "config.json").read_text())
        stored = {**dataclasses.asdict(TrainConfig()), **meta["config"]}
    except FileNotFoundError:
        stored = None                        # a marked folder without a config: a torn start
    except (OSError, ValueError, KeyError, TypeError) as e:
        if not force:
            raise ValueError(f"{out}/config.json is damaged ({type(e).__name__}: {e}); pass "
                             f"--force to replace the run in {out}") from None
        stored = None
    ours = dataclasses.asdict(c)
    done = training_status(out) == "finished" and (out / "model.pt").exists()
    if stored is not None and stored != ours:
        if not force:
            differ = sorted(k for k in ours if stored.get(k) != ours[k])
            raise ValueError(f"{out} holds a run of another config (it differs in "
                             f"{', '.join(differ)}); choose another --out, or pass --force to "
                             f"replace it")
    elif stored is not None and done:
        if resume and not force:
            return (f"{out}: this run already finished ({stored['epochs']} epochs); nothing to "
                    f"resume (see 'symoden-bench evaluate {out}', or --force to train it again)")
        if not force:
            raise ValueError(f"{out} already holds a finished run of this config; pass --force "
                             f"to train it again, or --resume to keep it")
    keep = resume and stored == ours and not done
    if stored == ours and not keep and (out / "checkpoint.pt").exists():
        print(f"note: the unfinished run in {out} starts afresh (--resume continues it from its "
              f"checkpoint)", file=sys.stderr)
    for p in out.iterdir():
        if p.is_file() and is_run_file(p.name) and p.name != MARKER and \
                not (keep and p.name in RESUME_FILES):
            p.unlink()
    return None
