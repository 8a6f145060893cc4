"""Checks of a results store against the preset it is meant to hold (the layout is documented in
`symoden_bench.runner`).

    >>> from symoden_bench import store, sweep
    >>> c = store.check("docs/results/hnn", sweep.load("hnn"))
    >>> c.complete, c.missing
    (True, [])
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from symoden_bench.sweep import Preset, RunSpec

TERMINAL = ("finished", "diverged")


class StoreError(ValueError):
    """A results folder this version cannot use (another format, another preset, not a store)."""


@dataclass
class Check:
    """What a store holds of a preset's runs, by run id."""

    done: list[str] = field(default_factory=list)         # finished or diverged
    missing: list[str] = field(default_factory=list)      # no folder
    unfinished: list[str] = field(default_factory=list)   # a folder without a terminal result
    mismatched: list[str] = field(default_factory=list)   # spec.json is not the preset's run
    extra: list[str] = field(default_factory=list)        # folders of runs the preset lacks

    @property
    def complete(self) -> bool:
        return not (self.missing or self.unfinished or self.mismatched or self.extra)

    @property
    def consistent(self) -> bool:
        """Nothing in the store that is not the preset's (it may still lack runs)."""
        return not (self.mismatched or self.extra)


def read_json(path: Path):
    """The parsed JSON file ``path``, or None where it is missing or not valid JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def run_id_of(spec) -> str | None:
    """The id a run folder's ``spec.json`` content hashes to, or None if it is not a run spec."""
    try:
        return RunSpec.from_dict(spec).id
    except (TypeError, KeyError, AttributeError):
        return None


def refuse_mixing(out, preset: Preset) -> None:
    """Raise `StoreError` if the store ``out`` holds sweeps of a preset of another name, or a run
    folder whose ``spec.json`` is not the run its name says (a hash mismatch): nothing is mixed
    silently."""
    out = Path(out)
    info = read_json(out / "store.json") or {}
    others = sorted({s.get("preset") for s in info.get("sweeps", [])} - {preset.name, None})
    if others:
        raise StoreError(f"{out} holds runs of preset {', '.join(map(repr, others))}, not "
                         f"{preset.name!r}; use another --out for this preset")
    runs = out / "runs"
    for d in sorted(runs.iterdir()) if runs.is_dir() else ():
        spec = read_json(d / "spec.json")
        if not d.is_dir() or spec is None or "external" in spec:
            continue
        run_id = run_id_of(spec)
        if run_id not in (d.name, None):
            raise StoreError(f"{d / 'spec.json'}: its run's id is {run_id}, not the folder's "
                             f"name; move the folder out of {runs} or restore its spec")


def check(out, preset: Preset) -> Check:
    """Compare the store ``out`` with ``preset``'s runs: a run is done when its ``result.json``
    is finished or diverged and its ``spec.json`` is exactly the preset's spec of that id (whose
    hash the id carries)."""
    runs = Path(out) / "runs"
    want = {s.id: s.to_dict() for s in preset.runs()}
    c = Check()
    for run_id, spec in want.items():
        d = runs / run_id
        if not d.is_dir():
            c.missing.append(run_id)
        elif read_json(d / "spec.json") != spec:
            c.mismatched.append(run_id)
        elif (read_json(d / "result.json") or {}).get("status") not in TERMINAL:
            c.unfinished.append(run_id)
        else:
            c.done.append(run_id)
    if runs.is_dir():
        for d in sorted(runs.iterdir()):
            if d.is_dir() and d.name not in want:
                c.extra.append(d.name)
    return c
