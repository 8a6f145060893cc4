"""The commands of ``symoden-bench``: each takes the parsed arguments, calls the package and
prints; returns the exit status."""

from __future__ import annotations

import shlex
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path


def data(args) -> int:
    from symoden_bench import data, tasks

    names = args.task or list(tasks.names())
    try:
        chosen = [tasks.get(n) for n in names]
    except KeyError as e:
        print(f"error: {e.args[0]}", file=sys.stderr)
        return 2
    paths = [data.cache_path(task, args.n_train, args.seed, args.cache_dir)    # checked: sizes
             for task in chosen]
    print(f"datasets: {len(chosen)} tasks, {args.n_train} training initial conditions, "
          f"seed {args.seed}, cache {args.cache_dir or data.default_cache_dir()}")
    for task, path in zip(chosen, paths):
        cached = path.exists() and not args.refresh
        t0 = time.perf_counter()
        ds = data.load(task, args.n_train, args.seed, args.cache_dir, refresh=args.refresh,
                       progress=not args.quiet)
        how = "read from cache" if cached else "generated"
        print(f"\n{ds.summary()}\n  {how} in {time.perf_counter() - t0:.2f} s")
    print(f"\n{len(chosen)} datasets ready in {args.cache_dir or data.default_cache_dir()}")
    return 0


def _evaluate_run(path, solver, beside=False) -> int:
    from symoden_bench import score

    m = score.score_run(path, solver, beside=beside)
    print(score.describe(m))
    print(f"  written to {' and '.join(f'{path}/{f}' for f in m['run']['files'])}")
    return 0


def train(args) -> int:
    import dataclasses

    from symoden_bench.runfolder import claim_run_folder
    from symoden_bench.train import Diverged, TrainConfig, train

    fields = {f.name for f in dataclasses.fields(TrainConfig)} & set(vars(args))
    config = TrainConfig(**{k: getattr(args, k) for k in fields},
                         dtype="float64" if args.float64 else args.precision)
    try:
        c = config.resolved()
    except KeyError as e:
        print(f"error: {e.args[0]}", file=sys.stderr)
        return 2
    from symoden_bench.models.layers import slow_bfloat16
    if c.dtype == "bfloat16" and (why := slow_bfloat16(c.device)):
        print(f"warning: --precision bfloat16: {why}; --precision float32 avoids it",
              file=sys.stderr)
    out = args.out or f"runs/{c.task}-{c.model}-n{c.n_train}-s{c.seed}"
    finished = claim_run_folder(out, c, resume=args.resume, force=args.force)
    if finished:
        print(finished)
        return 0
    print(f"training {c.model} on {c.task}: {c.epochs} epochs = {c.updates} Adam updates "
          f"(batch: {c.batch}), lr {c.lr:g}, weight decay {c.weight_decay:g}, tau {c.tau}, "
          f"{c.solver}, {c.dtype}{', compiled' if c.compile else ''}, {c.device}; "
          f"run folder {out}")
    try:
        run = train(c, out, progress=not args.quiet, resume=args.resume)
    except Diverged as e:
        print(f"error: diverged: {e}", file=sys.stderr)
        return 1
    print(f"final loss {run.history['loss'][-1]:.4g} after {run.history['wall_s'][-1]:.1f} s")
    return 0 if args.no_evaluate else _evaluate_run(run.path, None)


def evaluate(args) -> int:
    from symoden_bench import store

    # a store's record, or a run's own evaluation under another solver, is never overwritten
    # (the run's solver read from its config.json: score_run loads the model itself)
    in_store = store.store_of_run(args.run) is not None
    own = ((store.read_json(Path(args.run) / "config.json") or {}).get("config") or {}).get(
        "solver", "rk4")
    other_solver = args.solver is not None and args.solver != own
    return _evaluate_run(args.run, args.solver, beside=in_store or other_solver)


def _check_writable(*paths) -> None:
    """Fail before any work when an output file cannot be written."""
    from pathlib import Path
    import os
    for p in paths:
        if p is not None and not os.access(Path(p).resolve().parent, os.W_OK):
            raise OSError(f"cannot write {p}: {Path(p).resolve().parent} is not a writable folder")


def control(args) -> int:
    from symoden_bench.closedloop import record, scenarios
    from symoden_bench.train import load_run

    _check_writable(args.video, args.plot)
    name = args.scenario or scenarios.of_task(args.task)
    s = scenarios.get(name)
    run = load_run(args.run) if args.run else None
    if run is not None and run.config.task != s.model_task:
        raise ValueError(f"scenario {name} needs a model of task {s.model_task}, the run is of "
                         f"{run.config.task}")
    if args.ghost and run is None:
        raise ValueError("--ghost draws a learned model's prediction: give --run")
    law = {} if args.K_d is None else {"K_d": args.K_d}
    ep = record.run_scenario(name, model=run.model if run else None,
                             controller=args.controller, **law)
    # gains or a controller set by hand make a result of their own, beside the scenario's
    parts = [name]
    if args.controller not in (None, s.controller):
        parts.append(args.controller)
    if args.K_d not in (None, s.law.get("K_d")):
        parts.append(f"Kd{args.K_d:g}")
    result = "-".join(parts)
    source = f"the {run.config.model} model of {run.path}" if run else "the analytic model"
    written = record.record(ep, name, run_dir=run.path if run else None, plot=args.plot,
                            video=args.video, model=run.model if args.ghost else None,
                            title=f"{name} ({source})", result=result)
    print(f"{name}: {written['controller']} from {source}; {ep.x.shape[1] - 1} steps of "
          f"{ep.dt} s{', ' + record.law_text(written) if record.law_text(written) else ''}")
    ttt = written["time_to_target_s"]
    print(f"  reached: {written['reached']}, held: {written['held']}; time to target: "
          f"{'-' if ttt is None else format(ttt, '.3g')} s; return {written['return']:.4g}")
    print(f"  peak |u| {written['peak_abs_u']:.3g} (at the limit in "
          f"{100 * written['clipped_fraction']:.0f}% of the steps), effort "
          f"{written['effort']:.4g}" + (f"; failed: {written['failure']}"
                                        if written["failure"] else ""))
    if run is not None:
        print(f"  summary: {written['path']}")
    if args.plot:
        print(f"  plot: {args.plot}")
    if args.video:
        print(f"  video: {args.video} ({int(ep.steps[0]) + 1} frames)")
    return 0 if written["success"] else 1


def control_bench(args) -> int:
    from symoden_bench.closedloop import table
    with _sigterm_as_ctrl_c():
        try:
            return table.command(scenarios=args.scenarios, families=args.families,
                                 controllers=args.controllers, out=args.out, n=args.n,
                                 store=args.store, runs=args.runs or (),
                                 video=not args.no_video, workers=args.workers,
                                 backend=args.backend, address=args.address,
                                 progress=not args.quiet)
        except KeyboardInterrupt:
            return _interrupted(f"the finished cells are kept in the store {args.out}")


def sac(args) -> int:
    from symoden_bench.closedloop import sac
    out = sac.train(args.scenario, args.out, steps=args.steps, seed=args.seed)
    ep = sac.episodes(out)
    print(f"sac {args.scenario}: {args.steps} environment steps, {len(ep['return'])} episodes, "
          f"last return {ep['return'][-1]:.1f}; policy {out / 'sac.zip'}, learning curve "
          f"{out / 'learning-curve.png'}")
    return 0


def render(args) -> int:
    from symoden_bench import render, tasks
    from symoden_bench.train import load_run

    _check_writable(args.out)
    task = tasks.get(args.task)
    run = load_run(args.run) if args.run else None
    if run is not None and run.config.task != task.name:
        raise ValueError(f"the run is of task {run.config.task}, not {task.name}")
    video, u, steps = render.test_trajectory(task, args.index, args.steps,
                                             model=run.model if run else None)
    render.write_video(args.out, video, fps=1 / task.dt)
    print(f"{task.id} test trajectory {args.index} (u = {u.tolist()}), {steps} steps"
          + (", learned prediction as the translucent ghost" if run is not None else "")
          + f": {args.out} ({len(video)} frames)")
    return 0


def _interrupt(signum, frame):
    raise KeyboardInterrupt


@contextmanager
def _sigterm_as_ctrl_c():
    """Within the block, SIGTERM (`kill`) stops the command as Ctrl-C does."""
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _interrupted(kept: str) -> int:
    """One line on stderr after Ctrl-C: what is ``kept``, and the command that resumes; 130."""
    again = " ".join(shlex.quote(a) for a in ["symoden-bench", *sys.argv[1:]])
    print(f"\ninterrupted: {kept}; resume with: {again}", file=sys.stderr)
    return 130


def run(args) -> int:
    from symoden_bench import report, runner, sweep

    if args.address and args.backend != "ray":
        print("error: --address is the address of a Ray cluster: give --backend ray with it",
              file=sys.stderr)
        return 2
    values = {f"sweep.{key}": v for key, v in (("tasks", args.tasks), ("models", args.models),
                                                ("seeds", args.seeds)) if v}
    if args.device:
        values["train.device"] = args.device
    try:
        preset = sweep.load(args.preset, args.set or (), values, force=args.force)
    except sweep.PresetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or f"results/{preset.name}"
    with _sigterm_as_ctrl_c():
        try:
            summary = runner.run_sweep(preset, out, backend=args.backend, workers=args.workers,
                                       threads=args.threads, address=args.address,
                                       progress=not args.quiet)
        except KeyboardInterrupt:
            return _interrupted(f"finished runs and checkpoints are kept in {out}")
    print(f"{preset.name}: {len(summary.finished)} finished, {len(summary.skipped)} already done, "
          f"{len(summary.diverged)} diverged, {len(summary.failed)} failed, "
          f"{len(summary.unfinished)} unfinished"
          + (f", {len(summary.controlled)} control cells" if summary.controlled else "")
          + f", in {summary.wall_s:.0f} s")
    if not args.no_report:
        path = report.write(out, video=preset.control_video)
        print(f"report: {path / 'report.html'} (and report.md, results.csv, results.json)")
    if summary.unfinished:
        print("some runs did not finish (a worker died?): run the same command to resume",
              file=sys.stderr)
    return 0 if summary.complete else 1


def report(args) -> int:
    from symoden_bench import report
    path = report.write(args.results, args.out, force=args.force, video=not args.no_video)
    print(f"report: {path / 'report.html'} (and report.md, results.csv, results.json, figures/)")
    return 0


def score(args) -> int:
    import json

    from symoden_bench import score, store, tasks
    from symoden_bench._io import check_name

    task = tasks.get(args.task)
    check_name(args.name, "--name")
    out = store.open_store(args.results) if args.results else None    # refused before work
    if out is not None:
        store.external_entry(out, name=args.name, task=task.name, n_train=args.n_train,
                             data_seed=args.data_seed, replace=args.replace)
    if args.predictions:
        m = score.score_predictions(args.predictions, task, args.n_train, args.data_seed)
        source = str(args.predictions)
    else:
        m = score.score_model(score.load_field(args.field), task, args.n_train, args.data_seed)
        source = args.field
    score.check_finite(m, f"{args.name} ({source})")
    print(f"{args.name} on {m['dataset']['dataset']} ({source}):")
    print(score.describe(m))
    if out is not None:
        d = store.add_external(out, name=args.name, task=task.name, n_train=args.n_train,
                               data_seed=args.data_seed, source=source, metrics=m,
                               replace=args.replace)
        print(f"  added to {out} as {d.name}: 'symoden-bench report {out}' shows it")
    else:
        print(json.dumps({k: m[k] for k in ("train", "test", "prediction")}))
    return 0


def families(args) -> int:
    from symoden_bench import models, tasks

    for ref in args.extra:
        models.resolve(ref)
    rows = [("family", "from", "tasks", "exposes")]
    for name in models.names():
        cls = models.get(name)
        supported = [t for t in tasks.names() if models.supports(name, t)]
        rows.append((name, models.origin(name),
                     ", ".join(str(tasks.get(t).paper_task) for t in supported) or "none",
                     ", ".join(sorted(cls.exposes)) or "the vector field only"))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r[:3], widths)) + "  " + r[3])
    print(f"\ntasks by number: " + ", ".join(f"{tasks.get(t).paper_task} {t}"
                                            for t in tasks.names()))
    return 0


def bench(args) -> int:
    from symoden_bench import bench
    return bench.run(args.only or bench.DEFAULT, k=args.k, save=args.save, compare=args.compare,
                     fail_on=args.fail_on, storage=args.storage)


def profile(args) -> int:
    from symoden_bench import profiling
    p = profiling.profile_update(args.task, args.model, args.precision, repeats=args.repeats,
                                 threads=args.threads)
    print(p.table(top=args.top))
    return 0
