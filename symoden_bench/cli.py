"""The ``symoden-bench`` command line."""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
import time


def _data(args) -> int:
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


def _evaluate_run(path, solver) -> int:
    from symoden_bench import score

    m = score.score_run(path, solver)
    print(score.describe(m))
    print(f"  written to {path}/metrics.json and {path}/evaluation.png")
    return 0


def _train(args) -> int:
    import dataclasses

    from symoden_bench.train import Diverged, TrainConfig, claim_run_folder, train

    fields = {f.name for f in dataclasses.fields(TrainConfig)} & set(vars(args))
    config = TrainConfig(**{k: getattr(args, k) for k in fields},
                         dtype="float64" if args.float64 else args.precision)
    try:
        c = config.resolved()
    except KeyError as e:
        print(f"error: {e.args[0]}", file=sys.stderr)
        return 2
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


def _evaluate(args) -> int:
    return _evaluate_run(args.run, args.solver)


def _check_writable(*paths) -> None:
    """Fail before any work when an output file cannot be written."""
    from pathlib import Path
    import os
    for p in paths:
        if p is not None and not os.access(Path(p).resolve().parent, os.W_OK):
            raise OSError(f"cannot write {p}: {Path(p).resolve().parent} is not a writable folder")


def _control(args) -> int:
    from symoden_bench import control, tasks
    from symoden_bench.train import load_run

    _check_writable(args.video, args.plot)
    name = args.scenario or control.SCENARIO_OF_TASK.get(args.task)
    if name is None:
        print(f"error: no control scenario for task {args.task!r}; scenarios: "
              f"{', '.join(control.SCENARIOS)} (tasks {', '.join(control.SCENARIO_OF_TASK)})",
              file=sys.stderr)
        return 2
    s = control.SCENARIOS[name]
    task = tasks.get(s.task)
    run = load_run(args.run) if args.run else None
    if run is not None and run.config.task != s.task:
        raise ValueError(f"scenario {name} needs a model of task {s.task}, the run is of "
                         f"{run.config.task}")
    if args.ghost and run is None:
        raise ValueError("--ghost draws a learned model's prediction: give --run")
    result = control.run_scenario(name, model=run.model if run else None, u_limit=args.u_limit,
                                  K_d=args.K_d, damping_on=args.damping)
    source = f"the {run.config.model} model of {run.path}" if run else "the analytic model"
    summ = result.summary
    print(f"{name}: controller from {source}; {s.steps} steps of {task.dt} s, "
          f"{control.damping_text(summ)}")
    print(f"  success: {summ['success']} (within {summ['tolerance']} of the target for "
          f"{summ['hold_s']} s); time to target: {summ['time_to_target_s']} s")
    print(f"  final error {summ['final_error']:.3g}, final speed {summ['final_speed']:.3g}, "
          f"peak |u| {summ['peak_abs_u']:.3g}, effort {summ['effort']:.4g}")
    written = control.record(result, name, run_dir=run.path if run else None, plot=args.plot,
                             video=args.video, model=run.model if args.ghost else None,
                             title=f"{name} ({source})")
    if run is not None:
        print(f"  summary: {written['path']}")
    if args.plot:
        print(f"  plot: {args.plot}")
    if args.video:
        print(f"  video: {args.video} ({len(result.q)} frames)")
    return 0 if summ["success"] else 1


def _control_bench(args) -> int:
    from symoden_bench.controllers import bench
    return bench.command(scenarios=args.scenarios, families=args.families,
                         controllers=args.controllers, out=args.out, n=args.n, store=args.store,
                         runs=args.runs or (), video=not args.no_video)


def _render(args) -> int:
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


def _run(args) -> int:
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
        preset = sweep.load(args.preset, args.set or (), values)
    except sweep.PresetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or f"results/{preset.name}"
    previous = signal.signal(signal.SIGTERM, _interrupt)      # `kill` stops a sweep as Ctrl-C
    try:
        summary = runner.run_sweep(preset, out, backend=args.backend, workers=args.workers,
                                   threads=args.threads, address=args.address,
                                   progress=not args.quiet)
    except KeyboardInterrupt:
        again = " ".join(shlex.quote(a) for a in ["symoden-bench", *sys.argv[1:]])
        print(f"\ninterrupted: finished runs and checkpoints are kept in {out}; resume with: "
              f"{again}", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(f"{preset.name}: {len(summary.finished)} finished, {len(summary.skipped)} already done, "
          f"{len(summary.diverged)} diverged, {len(summary.failed)} failed, "
          f"{len(summary.unfinished)} unfinished, in {summary.wall_s:.0f} s")
    if not args.no_report:
        path = report.write(out)
        print(f"report: {path / 'report.html'} (and report.md, results.csv, results.json)")
    if summary.unfinished:
        print("some runs did not finish (a worker died?): run the same command to resume",
              file=sys.stderr)
    return 0 if summary.complete else 1


def _report(args) -> int:
    from symoden_bench import report
    path = report.write(args.results, args.out)
    print(f"report: {path / 'report.html'} (and report.md, results.csv, results.json, figures/)")
    return 0


def _score(args) -> int:
    import json

    from symoden_bench import score, store, tasks
    from symoden_bench._io import check_name

    task = tasks.get(args.task)
    check_name(args.name, "--name")
    out = store.open_store(args.results) if args.results else None    # refused before work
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
                               data_seed=args.data_seed, source=source, metrics=m)
        print(f"  added to {out} as {d.name}: 'symoden-bench report {out}' shows it")
    else:
        print(json.dumps({k: m[k] for k in ("train", "test", "prediction")}))
    return 0


def _bench(args) -> int:
    from symoden_bench import bench
    return bench.run(args.only or bench.DEFAULT, k=args.k, save=args.save, compare=args.compare,
                     fail_on=args.fail_on, storage=args.storage)


def _profile(args) -> int:
    from symoden_bench import profiling
    p = profiling.profile_update(args.task, args.model, args.precision, repeats=args.repeats,
                                 threads=args.threads)
    print(p.table(top=args.top))
    return 0


def _batch(text: str):
    if text in ("group", "full"):
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected 'group', 'full' or a positive size, got {text!r}")
    return value


def _count(least: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be >= {least}, got {value}")
        return value
    return parse


def _names(text: str) -> list[str]:
    """A comma-separated list: ``a,b`` -> ["a", "b"]."""
    return [v.strip() for v in text.split(",") if v.strip()]


def _seeds(text: str) -> list[int]:
    try:
        return [int(v) for v in _names(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers such as 0,1,2, got {text!r}") from None


def _task_and_family(sp, family=None) -> None:
    """Add ``--task`` (required) and, with ``family`` (True: required; a name: its default),
    ``--model``."""
    from symoden_bench import models, tasks
    sp.add_argument("--task", required=True, choices=tasks.names(True), metavar="TASK",
                    help=f"one of: {', '.join(tasks.names(True))}")
    if family:
        default = None if family is True else family
        sp.add_argument("--model", required=default is None, default=default, metavar="FAMILY",
                        choices=models.names(), help=f"one of: {', '.join(models.names())}"
                        + (f" (default: {default})" if default else ""))


def _run_args(rn) -> None:
    from symoden_bench import sweep
    rn.description = ("Expand a preset into runs (task x family x size x horizon x seed), train "
                      "and score each into its own folder of the results store, resume where an "
                      "earlier call stopped (finished runs are skipped), and write the report. "
                      "Presets: " + ", ".join(sweep.names()) + " (or a path to a .toml file).")
    rn.add_argument("preset", metavar="PRESET", help=f"one of {', '.join(sweep.names())}, or FILE.toml")
    rn.add_argument("--out", metavar="DIR", help="results store (default: results/PRESET)")
    rn.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a preset value, e.g. train.epochs=200 (repeatable)")
    rn.add_argument("--tasks", type=_names, metavar="A,B", help="only these tasks")
    rn.add_argument("--models", type=_names, metavar="A,B", help="only these families")
    rn.add_argument("--seeds", type=_seeds, metavar="0,1", help="these seeds")
    rn.add_argument("--device", help="cpu or cuda (one run per GPU)")
    rn.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="local process pool (default) or Ray (pip install 'symoden-bench[ray]')")
    rn.add_argument("--address", help="Ray cluster address (default: start Ray locally)")
    rn.add_argument("--workers", type=_count(1), help="runs at once (default: one per core)")
    rn.add_argument("--threads", type=_count(1), help="torch threads per run (default: "
                                                      "cores / workers)")
    rn.add_argument("--no-report", action="store_true", help="do not write the report")
    rn.add_argument("--quiet", action="store_true", help="no progress bars")
    rn.set_defaults(func=_run)


def _report_args(rp) -> None:
    rp.description = ("Tables beside the paper's numbers, figures, runs, provenance: report.md, "
                      "report.html (self-contained), results.csv, results.json.")
    rp.add_argument("results", metavar="RESULTS_DIR", help="a results store ('run' writes one)")
    rp.add_argument("--out", metavar="DIR", help="report folder (default: RESULTS_DIR/report)")
    rp.set_defaults(func=_report)


def _score_args(sc) -> None:
    sc.description = ("Score a model that is not ours with the benchmark's metrics: a torch "
                      "vector field f(x, u) -> dx/dt (--field MODULE:ATTR, a module instance, a "
                      "class or a function named make that builds one), or a .npz of predicted "
                      "trajectories (--predictions; format in symoden_bench.score). With "
                      "--results the scores join a results store, beside our families in its "
                      "report.")
    _task_and_family(sc)
    how = sc.add_mutually_exclusive_group(required=True)
    how.add_argument("--predictions", metavar="FILE.npz", help="predicted trajectories")
    how.add_argument("--field", metavar="MODULE:ATTR", help="an importable vector field")
    sc.add_argument("--name", default="external", help="its name in the report")
    sc.add_argument("--n-train", type=_count(1), default=64, metavar="N")
    sc.add_argument("--data-seed", type=_count(0), default=0)
    sc.add_argument("--results", metavar="DIR", help="add the scores to this results store")
    sc.set_defaults(func=_score)


def _data_args(d) -> None:
    from symoden_bench import tasks
    d.description = ("Generate the train / test / prediction sets of each task with MuJoCo's "
                     "RK4, cache them on disk, and print their shapes and where they are cached. "
                     "A second call reads the cache.")
    d.add_argument("--task", action="append", metavar="NAME",
                   help="task name or versioned id (repeatable; default: every task): "
                        + ", ".join(tasks.names()))
    d.add_argument("--n-train", type=_count(1), default=64, metavar="N",
                   help="number of training initial conditions (default: 64, the paper's)")
    d.add_argument("--seed", type=_count(0), default=0, help="random seed (default: 0)")
    d.add_argument("--cache-dir", metavar="DIR",
                   help="cache folder (default: $SYMODEN_BENCH_CACHE or ~/.cache/symoden-bench)")
    d.add_argument("--refresh", action="store_true", help="regenerate even if cached")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_data)


def _train_args(t) -> None:
    from symoden_bench.train import SCHEDULES, TrainConfig

    c = TrainConfig()
    t.description = (f"Train a model family on a task's training windows (the paper's settings "
                     f"by default: {c.n_train} initial conditions, tau = {c.tau}, {c.epochs} "
                     f"epochs of one Adam update per control group), store the run (config, "
                     f"history, checkpoint) and evaluate it.")
    _task_and_family(t, family=True)
    for flag, kind, what in (  # TrainConfig's fields, with its defaults
            ("epochs", _count(1), "epochs"), ("n-train", _count(1), "training initial conditions"),
            ("tau", _count(1), "time horizon"), ("seed", _count(0), "training seed"),
            ("batch", _batch, "'group' (one update per control group, the paper's), 'full', or "
                              "a minibatch size"),
            ("schedule", str, "learning-rate schedule: constant (the paper's) or cosine (decay "
                              "to lr/100 over the run)"),
            ("lr", float, "Adam learning rate"), ("weight-decay", float, "weight decay"),
            ("solver", str, "ODE method: rk4 (classic), dopri5, ..."),
            ("device", str, "cpu or cuda")):
        default = getattr(c, flag.replace("-", "_"))
        shown = "the paper's, per task" if default is None else default
        t.add_argument(f"--{flag}", type=kind, default=default,
                       choices=SCHEDULES if flag == "schedule" else None,
                       metavar="N" if flag == "n-train" else None,
                       help=f"{what} (default: {shown})")
    t.add_argument("--float64", action="store_true", help="train in float64 (default: float32)")
    t.add_argument("--precision", choices=("float32", "bfloat16"), default=c.dtype,
                   help="float32 or bfloat16: mixed precision, the hidden layers' matrix products "
                        "in bfloat16, all else float32 (faster on CPUs with AMX and on GPUs); "
                        f"default: {c.dtype}")
    t.add_argument("--compile", action="store_true", default=c.compile,
                   help="train through torch.compile of the vector field (faster per update "
                        "after a one-off compilation of ~15-30 s; needs a C++ compiler on CPU)")
    t.add_argument("--out", metavar="DIR", help="run folder (default: runs/TASK-MODEL-nN-sSEED)")
    t.add_argument("--resume", action="store_true",
                   help="continue from the run folder's last checkpoint (every 10 epochs) when "
                        "it holds one of the same config")
    t.add_argument("--force", action="store_true",
                   help="replace the run in --out when it is of another config, or finished")
    t.add_argument("--no-evaluate", action="store_true", help="skip the evaluation")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_train)


def _evaluate_args(e) -> None:
    e.description = ("Train / test / prediction errors per trajectory (mean, std), energy along "
                     "predictions, unseen initial conditions and controls, learned M^-1, V, g "
                     "against the truth.")
    e.add_argument("run", metavar="RUN_DIR", help="a folder written by 'symoden-bench train'")
    e.add_argument("--solver", help="ODE method for the rollouts (default: the run's)")
    e.set_defaults(func=_evaluate)


def _control_args(c) -> None:
    from symoden_bench import control
    c.description = ("Synthesise the energy-shaping controller of a scenario from the analytic "
                     "model, or from a trained SymODEN (--run), and run it in closed loop on the "
                     "MJCF system. Exit status 0 when the target is reached and held.")
    which = c.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", choices=list(control.SCENARIOS), metavar="NAME",
                       help=f"one of: {', '.join(control.SCENARIOS)}")
    which.add_argument("--task", choices=list(control.SCENARIO_OF_TASK), metavar="TASK",
                       help="the scenario of a task: " + ", ".join(
                           f"{k} -> {v}" for k, v in control.SCENARIO_OF_TASK.items()))
    c.add_argument("--run", metavar="RUN_DIR", help="a trained SymODEN run of the scenario's task")
    c.add_argument("--u-limit", type=float, help="actuator limit |u| <= U (default: none)")
    c.add_argument("--K-d", type=float, dest="K_d",
                   help="damping gain (default: the scenario's, in docs/control.md)")
    c.add_argument("--damping", choices=["p", "v"],
                   help="damping on v = dq/dt or on the momentum p = M dq/dt (default: the "
                        "scenario's, dq/dt; a learned model's K_d on dq/dt acts as K_d times its "
                        "scale beta, on p as K_d whatever beta)")
    c.add_argument("--video", metavar="FILE", help="write a video (.mp4 or .gif)")
    c.add_argument("--ghost", action="store_true",
                   help="in the video, the learned model's open-loop prediction as a ghost")
    c.add_argument("--plot", metavar="FILE", help="write the states and controls (.png)")
    c.set_defaults(func=_control)


def _control_bench_args(c) -> None:
    from symoden_bench.controllers import bench
    c.description = ("Every family's learned model drives the true MuJoCo system through each "
                     "controller that can use it (energy swing-up + LQR catch, MPPI, energy "
                     "shaping), N seeded initial states per cell, the true model as the ceiling. "
                     "Writes DIR/results.json, DIR/cells.json and the report DIR/report.md.")
    c.add_argument("--scenarios", nargs="+", metavar="NAME",
                   help=f"default: all of {', '.join(bench.SCENARIOS)}")
    c.add_argument("--families", nargs="+", metavar="FAMILY",
                   help=f"default: each scenario's ({', '.join(bench.FAMILIES)})")
    c.add_argument("--controllers", nargs="+", metavar="NAME",
                   help=f"default: each scenario's ({', '.join(bench.CONTROLLERS)})")
    c.add_argument("--n", type=_count(1), default=bench.N_DEFAULT,
                   help=f"initial states per cell (default: {bench.N_DEFAULT})")
    c.add_argument("--store", default=bench.REFERENCE_STORE, metavar="DIR",
                   help=f"results store of the models, its seed-0 runs (default: "
                        f"{bench.REFERENCE_STORE})")
    c.add_argument("--runs", nargs="+", metavar="RUN_DIR",
                   help="run folders whose models replace the store's of their (task, family)")
    c.add_argument("--no-video", action="store_true", help="no video grid")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder")
    c.set_defaults(func=_control_bench)


def _bench_args(b) -> None:
    from symoden_bench import bench
    b.description = ("Run the pytest-benchmark files of tests/benchmarks/: training updates of "
                     "the fast path against the reference method (the paper's public code's "
                     "way), matrix-multiply FLOP/s of this machine, model evaluations, "
                     "ground-truth generation, rendering and control. Results are saved the "
                     "pytest-benchmark way (--save), and a later run can be compared with a "
                     "saved one (--compare), failing on a regression threshold (--fail-on).")
    b.add_argument("--only", action="append", choices=list(bench.FILES),
                   help="one group of benchmarks (repeatable; default: all but convergence, "
                        "the time to the paper's error, which takes an hour or more on a CPU)")
    b.add_argument("-k", metavar="EXPR", help="pytest -k expression to select benchmarks")
    b.add_argument("--save", metavar="NAME", help="save the results as NAME")
    b.add_argument("--compare", nargs="?", const="", metavar="NUM",
                   help="compare with the latest saved run (or run NUM)")
    b.add_argument("--fail-on", metavar="EXPR",
                   help="with --compare, fail on a regression, e.g. mean:10%%")
    b.add_argument("--storage", metavar="DIR", help="where saved runs live (default: "
                                                    "docs/benchmarks of the checkout)")
    b.set_defaults(func=_bench)


def _profile_args(pr) -> None:
    pr.description = ("Time every operation of one training update at the paper's settings (one "
                      "control group's windows, a fresh model), grouped by kind: wide and thin "
                      "matrix products (with their achieved GFLOP/s), large and small other "
                      "operations, and the time outside operations (Python, autograd). CPU.")
    _task_and_family(pr, family="symoden")
    pr.add_argument("--precision", choices=("float32", "bfloat16"), default="float32",
                    help="float32 (default) or bfloat16 mixed precision")
    pr.add_argument("--repeats", type=_count(1), default=3,
                    help="updates timed (default: 3, after 2 of warm-up)")
    pr.add_argument("--threads", type=_count(1), help="torch threads (default: torch's)")
    pr.add_argument("--top", type=_count(0), default=12,
                    help="operations listed by time (default: 12)")
    pr.set_defaults(func=_profile)


def _render_args(r) -> None:
    from symoden_bench import tasks
    r.description = ("Render a test trajectory of a task from MuJoCo off-screen, optionally with "
                     "a trained model's open-loop prediction as a translucent ghost.")
    r.add_argument("--task", required=True, choices=tasks.names(True), metavar="TASK")
    r.add_argument("--run", metavar="RUN_DIR", help="draw this run's prediction as a ghost")
    r.add_argument("--index", type=int, default=0, help="test trajectory (default: 0)")
    r.add_argument("--steps", type=_count(1), help="steps of dt (default: the prediction length)")
    r.add_argument("--out", required=True, metavar="FILE", help="video file (.mp4 or .gif)")
    r.set_defaults(func=_render)


# command -> (its line in --help, what adds its arguments): a command's arguments, and what
# they import (torch, MuJoCo), are built only when that command runs
_COMMANDS = {
    "run": ("run a benchmark preset (sweep of trainings), then write its report", _run_args),
    "report": ("write the report of a results store", _report_args),
    "score": ("score your own model or predictions on a task's frozen dataset", _score_args),
    "data": ("generate (or read from the cache) the datasets of the paper's tasks", _data_args),
    "train": ("train one model family on one task, then evaluate it", _train_args),
    "evaluate": ("score a trained run; writes RUN_DIR/metrics.json", _evaluate_args),
    "control": ("energy-shaping control of a paper scenario in MuJoCo (+ plot, video)",
                _control_args),
    "control-bench": ("closed-loop control benchmark of every family's model (results.json, "
                      "report)", _control_bench_args),
    "bench": ("speed benchmarks (pytest-benchmark), printed as a readable table", _bench_args),
    "profile": ("where one training update's time goes, by kind of operation", _profile_args),
    "render": ("video of a ground-truth test trajectory (+ a model's ghost)", _render_args),
}


def _parser(command: str | None = "*") -> argparse.ArgumentParser:
    """The command line, with the arguments of ``command`` (``"*"``: of every command; None:
    of none, for ``--help``)."""
    from symoden_bench import __version__
    p = argparse.ArgumentParser(
        prog="symoden-bench",
        description="Benchmark for learning controlled Hamiltonian dynamics (SymODEN, ICLR 2020) "
                    "on exact MuJoCo ground truth.")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (line, add_arguments) in _COMMANDS.items():
        sp = sub.add_parser(name, help=line)
        if command in ("*", name):
            add_arguments(sp)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = _parser(next((a for a in argv if not a.startswith("-")), None))
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except (ValueError, RuntimeError, OSError, ArithmeticError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except MemoryError as e:
        print(f"error: out of memory{': ' + str(e) if str(e) else ''} (ask for less: fewer "
              f"initial conditions, steps or runs at once)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
