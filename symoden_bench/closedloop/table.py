"""The control benchmark in a results store: running the planned cells
(`symoden_bench.closedloop.cells.plan`) as the store's records on the runner's local pool or Ray
(`run`), and the ``control-bench`` command.

    >>> from symoden_bench.closedloop import table
    >>> rows = table.run(["pendulum-swingup-u2"], families=["truth", "symoden"], out="ctl/")
    >>> rows[0]["reached"], rows[0]["held"]

A store grows by cells: another selection run into the same store adds its cells, one already
there (the same spec: scenario, family, controller, n, settings and model file) is kept.
"""

from __future__ import annotations

import sys
from pathlib import Path

from symoden_bench import store as _store
from symoden_bench.closedloop.cells import N_DEFAULT, REFERENCE_STORE, BenchError, plan
from symoden_bench.closedloop.scenarios import SCENARIOS, expand


def run(scenarios=None, families=None, controllers=None, out="control-bench", *,
        n: int = N_DEFAULT, store=REFERENCE_STORE, runs=(), video: bool = True,
        workers: int = 1, backend: str = "local", address: str | None = None,
        progress: bool = False, not_run: list | None = None) -> list[dict]:
    """Run the benchmark's cells into the results store ``out`` (created where new), each a
    record (`symoden_bench.closedloop.cellstore`) done by `symoden_bench.runner` on ``backend``
    with ``workers`` processes, one thread each; a cell already in the store is kept, so an
    interrupted call resumes where it stopped. Then the store's report (with ``video``, one
    video grid per scenario). Returns the rows of the cells asked for, in the table's order;
    the cells that could not run (why) are appended to ``not_run``."""
    from symoden_bench import report, runner
    from symoden_bench.closedloop import cellstore

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BenchError(f"--out {out} is a file, not a folder")
    names = expand(scenarios)
    todo, skipped = plan(names, families, controllers, store, runs)     # checks every name
    if not todo:
        raise BenchError("nothing to run, every cell is refused or has no model: " + "; ".join(
            f"{c['scenario']}/{c['family']}/{c['controller']}: {c['reason']}" for c in skipped)
            if skipped else "nothing to run")
    # the robustness scenarios after their nominal ones, so that they take the controllers
    # that did best there (`best_controllers`) in the same call
    phases = [p for p in ([n for n in names if not SCENARIOS[n].nominal],
                          [n for n in names if SCENARIOS[n].nominal]) if p]
    try:
        _store.open_store(out)
    except _store.StoreError as e:
        raise BenchError(str(e)) from None
    specs, unfinished = [], []
    with runner.lock(out, "control benchmark"):
        for phase in phases:
            todo, skipped = plan(phase, families, controllers, store, runs,
                                 chosen=best_controllers(out, n))
            # the longest cells first (MPC from a learned model replans every step), so that
            # the last one to finish is short
            todo.sort(key=lambda t: (t[2] != "mppi-lqr", t[1] == "truth"))
            these = [cellstore.spec_of(s, fam, c, mr, n, home=out) for s, fam, c, mr in todo]
            specs += these
            summary = runner.run_records(
                out, _store.CONTROL_BENCH, "symoden-bench control-bench",
                {"scenarios": phase, "families": families, "controllers": controllers, "n": n,
                 "store": None if store is None else str(store), "runs": [str(r) for r in runs]},
                these, backend=backend, workers=workers, threads=1, address=address,
                progress=progress, not_run=skipped)
            unfinished += summary.unfinished
            if not_run is not None:
                not_run += skipped
        report.write(out, video=video)
    if unfinished:
        print(f"  unfinished: {len(unfinished)} cell(s) lost a worker; the same command "
              f"runs them again", file=sys.stderr)
    got = {c["id"]: c for c in cellstore.collect(out)}
    from symoden_bench.closedloop.page import order
    rows = sorted((got[s.id]["row"] for s in specs if got.get(s.id, {}).get("row")),
                  key=lambda r: order((r["scenario"], r["family"], r["controller"])))
    for s in specs:
        if got.get(s.id, {}).get("status") == "failed":
            print(f"  failed: {s.id}: {got[s.id]['reason']}", file=sys.stderr)
    return rows


def best_controllers(out, n: int) -> dict:
    """(robustness scenario, family, model run or None) -> that model's best controller on the
    nominal scenario, among the store ``out``'s current cells of ``n`` starts: the most held,
    then the most reached, then the shortest median time to target. A model without such a
    nominal cell gets every controller."""
    from symoden_bench.closedloop import cellstore
    if not (Path(out) / "store.json").is_file():
        return {}
    best = {}
    for c in cellstore.collect(out):
        r = c["row"]
        if not c["current"] or r["n"] != n:
            continue
        rank = (r["held"], r["reached"], -(r["median_time_to_target_s"] or float("inf")))
        key = (r["scenario"], r["family"], (c["spec"].get("model") or {}).get("run"))
        if key not in best or rank > best[key][0]:
            best[key] = (rank, r["controller"])
    return {(name, fam, run): controller for name, s in SCENARIOS.items() if s.nominal
            for (nominal, fam, run), (_, controller) in best.items() if nominal == s.nominal}


def _names(values) -> list | None:
    """Names given as separate words or comma-separated ones; None where not given."""
    if not values:
        return None
    return [w for v in values for w in str(v).split(",") if w.strip()]


def command(scenarios=None, families=None, controllers=None, out="control-bench", *,
            n: int = N_DEFAULT, store=REFERENCE_STORE, runs=(), video: bool = True,
            workers: int = 1, backend: str = "local", address: str | None = None,
            progress: bool = True) -> int:
    """``symoden-bench control-bench``: run, print one line per cell and per cell not run, and
    return the exit status (0; BenchError for a request that cannot run at all)."""
    skipped = []
    rows = run(_names(scenarios), _names(families), _names(controllers), out, n=n, store=store,
               runs=runs, video=video, workers=workers, backend=backend, address=address,
               progress=progress, not_run=skipped)
    for c in skipped:
        print(f"  not run: {c['scenario']} / {c['family']} / {c['controller']}: {c['why']}: "
              f"{c['reason']}", file=sys.stderr)
    print(f"{len(rows)} cells in the store {out}; report {Path(out) / 'report' / 'report.md'}")
    return 0
