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


def _print_metrics(m: dict) -> None:
    print(f"  {'split':<22} {'mean':>12} {'std':>12}   (per-trajectory squared error)")
    rows = [("train", m["train"]), ("test", m["test"]), ("prediction", m["prediction"])]
    if "prediction_unseen" in m:
        rows.append(("prediction, unseen ICs", m["prediction_unseen"]))
    rows += [(f"controls: {k}", v) for k, v in m.get("controls_unseen", {}).items()]
    for name, v in rows:
        print(f"  {name:<22} {v['mean']:>12.4g} {v['std']:>12.4g}")
    d = m["energy_drift_unforced"]
    print(f"  energy drift of unforced predictions: mean {d['mean']:.3g} J, max {d['max']:.3g} J "
          f"(ground truth {d['ground_truth_max']:.1e} J)")
    if "learned" in m:
        L = m["learned"]
        print(f"  learned vs true (after beta = {L['beta']:.4g}): relative error M^-1 "
              f"{L['M_inv_rel_error']:.3g}, V {L['V_rel_error']:.3g}, g {L['g_rel_error']:.3g}")


def _evaluate_run(path, solver) -> int:
    from symoden_bench import score

    m = score.score_run(path, solver)
    r = m["run"]
    print(f"{r['model']} on {m['dataset']['dataset']}: {r['n_params']} parameters, {r['epochs']} "
          f"epochs = {r['updates']} updates (batch: {r['batch']}), trained in "
          f"{r['train_wall_s']:.0f} s")
    _print_metrics(m)
    print(f"  written to {path}/metrics.json and {path}/evaluation.png")
    return 0


def _train(args) -> int:
    from symoden_bench.train import Diverged, TrainConfig, train

    config = TrainConfig(task=args.task, model=args.model, n_train=args.n_train, seed=args.seed,
                         tau=args.tau, epochs=args.epochs, batch=args.batch,
                         schedule=args.schedule, lr=args.lr,
                         weight_decay=args.weight_decay, solver=args.solver,
                         dtype="float64" if args.float64 else args.precision, device=args.device,
                         compile=args.compile)
    try:
        c = config.resolved()
    except KeyError as e:
        print(f"error: {e.args[0]}", file=sys.stderr)
        return 2
    out = args.out or f"runs/{c.task}-{c.model}-n{c.n_train}-s{c.seed}"
    finished = _claim_run_folder(out, c, resume=args.resume, force=args.force)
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


def _claim_run_folder(out, c, *, resume: bool, force: bool) -> str | None:
    """Make ``out`` ready for a run of config ``c``, so that no folder ever holds files of two
    runs: a new or empty folder is used as it is; a run of another config, or a finished run of
    this one, is replaced only with ``force`` (its files removed first); a folder that is not a
    run folder is refused. With ``resume``, an unfinished run of this config keeps its checkpoint;
    a finished one is left as it is, and the line saying so is returned."""
    import dataclasses
    import json
    from pathlib import Path

    from symoden_bench.store import is_run_file, training_status
    from symoden_bench.train import TrainConfig

    out = Path(out)
    if not out.exists() or not any(out.iterdir()):
        return None
    try:
        meta = json.loads((out / "config.json").read_text())
        stored = {**dataclasses.asdict(TrainConfig()), **meta["config"]}
    except FileNotFoundError:
        if any(not is_run_file(p.name) for p in out.iterdir()):
            raise ValueError(f"{out} exists and is not a run folder (no config.json); choose a "
                             f"new or empty folder") from None
        stored = None                        # run files without a config: a torn start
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
        if p.is_file() and is_run_file(p.name) and \
                not (keep and p.name in ("checkpoint.pt", "history.json")):
            p.unlink()
    return None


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
    overrides = list(args.set or [])
    for key, value in (("tasks", args.tasks), ("models", args.models), ("seeds", args.seeds)):
        if value:
            items = [v.strip() for v in value.split(",") if v.strip()]
            quoted = ", ".join(v if key == "seeds" else f'"{v}"' for v in items)
            overrides.append(f"sweep.{key}=[{quoted}]")
    if args.device:
        overrides.append(f'train.device="{args.device}"')
    try:
        preset = sweep.load(args.preset, overrides)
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


def _field(spec: str):
    """The vector field named by ``--field MODULE:ATTR``: the module is imported from the current
    folder too (a console script does not put it on sys.path); a class, or a function named
    ``make``, is called to build it."""
    import importlib
    import os

    mod, _, attr = spec.partition(":")
    if not mod or not attr:
        raise ValueError(f"--field must be MODULE:ATTRIBUTE, got {spec!r}")
    added = os.getcwd() not in sys.path and "" not in sys.path
    if added:
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(mod)
    except ImportError as e:
        raise ValueError(f"--field {spec}: cannot import module {mod!r} ({e})") from None
    finally:
        if added:
            sys.path.remove(os.getcwd())
    try:
        f = getattr(module, attr)
    except AttributeError:
        raise ValueError(f"--field {spec}: module {mod!r} ({module.__file__}) has no attribute "
                         f"{attr!r}") from None
    if isinstance(f, type) or (callable(f) and getattr(f, "__name__", "") == "make"):
        f = f()
    if not callable(f):
        raise ValueError(f"--field {spec}: {attr} is a {type(f).__name__}, not a callable "
                         f"f(x, u)")
    return f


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
        m = score.score_model(_field(args.field), task, args.n_train, args.data_seed)
        source = args.field
    score.check_finite(m, f"{args.name} ({source})")
    print(f"{args.name} on {m['dataset']['dataset']} ({source}):")
    _print_metrics(m)
    if out is not None:
        d = store.add_external(out, name=args.name, task=task.name, n_train=args.n_train,
                               data_seed=args.data_seed, source=source, metrics=m)
        print(f"  added to {out} as {d.name}: 'symoden-bench report {out}' shows it")
    else:
        print(json.dumps({k: m[k] for k in ("train", "test", "prediction")}))
    return 0


_BENCH_FILES = {"training": "test_bench_training.py", "convergence": "test_bench_convergence.py",
                "models": "test_bench_models.py",
                "simulate": "test_bench_simulate.py", "control": "test_bench_control.py"}


def _bench_table(results: dict) -> str:
    """A readable table of a pytest-benchmark JSON: time per call, the ratio to the fastest of
    its group, the speed-up over the group's reference method where it has one, GFLOP/s where
    the benchmark counted its FLOPs, and peak memory."""
    by_group = {}
    for b in results["benchmarks"]:
        by_group.setdefault(b["group"] or "", []).append(b)
    matmul = {b["name"].split("[")[1].split("-")[0]: b["extra_info"]["flops"] / b["stats"]["mean"]
              for b in results["benchmarks"]
              if b["name"].startswith("test_matmul") and "float32" in b["name"]}
    matmul32 = max(matmul.values(), default=None)

    def cost(b):          # time-to-target runs: the training seconds, evaluation left out
        return b.get("extra_info", {}).get("train_s") or b["stats"]["mean"]

    lines = []
    for group, bs in by_group.items():
        lines.append(f"\n{group}")
        best = min(b["stats"]["mean"] for b in bs)
        reference = next((b for b in bs if b["name"].endswith(("-reference]", "[reference]"))),
                         None)
        for b in sorted(bs, key=lambda b: b["stats"]["mean"]):
            mean, info = b["stats"]["mean"], b.get("extra_info", {})
            extra = []
            if reference is not None and b is not reference:
                extra.append(f"{cost(reference) / cost(b):5.2f}x faster than the reference")
            if "flops" in info:
                gf = info["flops"] / mean / 1e9
                extra.append(f"{gf:7.1f} GFLOP/s")
                ref = matmul.get(info.get("matmul"))
                if ref and not b["name"].startswith("test_matmul"):
                    extra.append(f"{100 * gf * 1e9 / ref:4.0f}% of float32 matmul at "
                                 f"{info['matmul']}")
            if "window_steps" in info:
                extra.append(f"{info['window_steps'] / mean:9.0f} window-steps/s")
            if "epochs" in info and "reached" in info:
                extra.append(f"{'reached' if info['reached'] else 'not reached'} at epoch "
                             f"{info['epochs']} (test error {info['test_error']:.3g}), "
                             f"{info['train_s']:.1f} s of training")
            if "peak_rss_MiB" in info:
                extra.append(f"peak {info['peak_rss_MiB']:.0f} MiB")
            name = b["name"].replace("test_", "", 1)
            lines.append(f"  {name:<58} {mean * 1e3:10.2f} ms  x{mean / best:5.2f}  "
                         + "  ".join(extra))
    if matmul32:
        lines.append(f"\nbest float32 matmul here: {matmul32 / 1e9:.0f} GFLOP/s")
    return "\n".join(lines)


def _bench(args) -> int:
    import json
    import subprocess
    import tempfile
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    bench_dir = root / "tests" / "benchmarks"
    if not bench_dir.is_dir():
        print("error: 'bench' needs the source checkout: the benchmark files live in "
              "tests/benchmarks/ of the repository (pip install -e .)", file=sys.stderr)
        return 2
    chosen = args.only or [k for k in _BENCH_FILES if k != "convergence"]
    files = [str(bench_dir / _BENCH_FILES[k]) for k in chosen]
    storage = Path(args.storage or root / "docs" / "benchmarks").resolve()
    with tempfile.TemporaryDirectory() as tmp:
        out_json = Path(tmp) / "bench.json"
        cmd = [sys.executable, "-m", "pytest", *files, "-q", "-p", "no:cacheprovider",
               "--benchmark-enable", "--benchmark-only", f"--benchmark-json={out_json}",
               f"--benchmark-storage=file://{storage}", "--benchmark-columns=mean,stddev,rounds"]
        if args.save:
            cmd.append(f"--benchmark-save={args.save}")
        if args.compare is not None:
            cmd.append("--benchmark-compare" + (f"={args.compare}" if args.compare else ""))
            if args.fail_on:
                cmd.append(f"--benchmark-compare-fail={args.fail_on}")
        if args.k:
            cmd += ["-k", args.k]
        cmd += ["-m", "slow or not slow"]            # the slow-marked ones too (compiled)
        try:
            import pygal  # noqa: F401
            cmd.append(f"--benchmark-histogram={storage / 'histogram'}")
        except ImportError:
            pass
        rc = subprocess.run(cmd, cwd=root).returncode
        if out_json.exists():
            print(_bench_table(json.loads(out_json.read_text())))
    if args.save:
        print(f"\nsaved under {storage}; compare a later run with "
              f"'symoden-bench bench --compare --fail-on mean:10%'")
    return rc


def _profile(args) -> int:
    import torch

    from symoden_bench import models, profiling, tasks

    if args.threads:
        torch.set_num_threads(args.threads)
    if not models.supports(args.model, tasks.get(args.task)):
        raise ValueError(f"model family {args.model!r} does not support task {args.task!r}")
    p = profiling.profile_update(args.task, args.model, args.precision, repeats=args.repeats)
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


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="symoden-bench",
        description="Benchmark for learning controlled Hamiltonian dynamics (SymODEN, ICLR 2020) "
                    "on exact MuJoCo ground truth.")
    from symoden_bench import __version__
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    from symoden_bench import tasks
    from symoden_bench import sweep
    rn = sub.add_parser(
        "run", help="run a benchmark preset (sweep of trainings), then write its report",
        description="Expand a preset into runs (task x family x size x horizon x seed), train and "
                    "score each into its own folder of the results store, resume where an earlier "
                    "call stopped (finished runs are skipped), and write the report. Presets: "
                    + ", ".join(sweep.names()) + " (or a path to a .toml file).")
    rn.add_argument("preset", metavar="PRESET", help=f"one of {', '.join(sweep.names())}, or FILE.toml")
    rn.add_argument("--out", metavar="DIR", help="results store (default: results/PRESET)")
    rn.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a preset value, e.g. train.epochs=200 (repeatable)")
    rn.add_argument("--tasks", metavar="A,B", help="only these tasks")
    rn.add_argument("--models", metavar="A,B", help="only these families")
    rn.add_argument("--seeds", metavar="0,1", help="these seeds")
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

    rp = sub.add_parser("report", help="write the report of a results store",
                        description="Tables beside the paper's numbers, figures, runs, "
                                    "provenance: report.md, report.html (self-contained), "
                                    "results.csv, results.json.")
    rp.add_argument("results", metavar="RESULTS_DIR", help="a results store ('run' writes one)")
    rp.add_argument("--out", metavar="DIR", help="report folder (default: RESULTS_DIR/report)")
    rp.set_defaults(func=_report)

    sc = sub.add_parser(
        "score", help="score your own model or predictions on a task's frozen dataset",
        description="Score a model that is not ours with the benchmark's metrics: a torch vector "
                    "field f(x, u) -> dx/dt (--field MODULE:ATTR, a module instance, a class or a "
                    "function named make that builds one), or a .npz of predicted trajectories "
                    "(--predictions; format in symoden_bench.score). With --results the scores "
                    "join a results store, beside our families in its report.")
    sc.add_argument("--task", required=True, choices=tasks.names(True), metavar="TASK")
    how = sc.add_mutually_exclusive_group(required=True)
    how.add_argument("--predictions", metavar="FILE.npz", help="predicted trajectories")
    how.add_argument("--field", metavar="MODULE:ATTR", help="an importable vector field")
    sc.add_argument("--name", default="external", help="its name in the report")
    sc.add_argument("--n-train", type=_count(1), default=64, metavar="N")
    sc.add_argument("--data-seed", type=_count(0), default=0)
    sc.add_argument("--results", metavar="DIR", help="add the scores to this results store")
    sc.set_defaults(func=_score)


    d = sub.add_parser(
        "data", help="generate (or read from the cache) the datasets of the paper's tasks",
        description="Generate the train / test / prediction sets of each task with MuJoCo's RK4, "
                    "cache them on disk, and print their shapes and where they are cached. "
                    "A second call reads the cache.")
    d.add_argument("--task", action="append", metavar="NAME",
                   help="task name or versioned id (repeatable; default: every task): "
                        "pendulum-qp, pendulum-embed, cartpole, acrobot, cartpole-fa, acrobot-fa")
    d.add_argument("--n-train", type=_count(1), default=64, metavar="N",
                   help="number of training initial conditions (default: 64, the paper's)")
    d.add_argument("--seed", type=_count(0), default=0, help="random seed (default: 0)")
    d.add_argument("--cache-dir", metavar="DIR",
                   help="cache folder (default: $SYMODEN_BENCH_CACHE or ~/.cache/symoden-bench)")
    d.add_argument("--refresh", action="store_true", help="regenerate even if cached")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_data)

    from symoden_bench import models, tasks
    t = sub.add_parser(
        "train", help="train one model family on one task, then evaluate it",
        description="Train a model family on a task's training windows (the paper's settings by "
                    "default: 64 initial conditions, tau = 3, 1000 epochs of one Adam update per "
                    "control group), store the run (config, history, checkpoint) and evaluate it.")
    t.add_argument("--task", required=True, choices=tasks.names(True), metavar="TASK",
                   help=f"one of: {', '.join(tasks.names(True))}")
    t.add_argument("--model", required=True, choices=models.names(), metavar="FAMILY",
                   help=f"one of: {', '.join(models.names())}")
    t.add_argument("--epochs", type=_count(1), default=1000, help="epochs (default: 1000)")
    t.add_argument("--n-train", type=_count(1), default=64, metavar="N",
                   help="training initial conditions (default: 64)")
    t.add_argument("--tau", type=_count(1), default=3, help="time horizon (default: 3)")
    t.add_argument("--seed", type=_count(0), default=0, help="training seed (default: 0)")
    t.add_argument("--batch", default="group", type=_batch,
                   help="'group' (one update per control group, the paper's; default), 'full', "
                        "or a minibatch size")
    t.add_argument("--schedule", choices=("constant", "cosine"), default="constant",
                   help="learning-rate schedule: constant (the paper's; default) or cosine "
                        "(decay to lr/100 over the run)")
    t.add_argument("--lr", type=float, help="Adam learning rate (default: the paper's per task)")
    t.add_argument("--weight-decay", type=float, help="weight decay (default: the paper's)")
    t.add_argument("--solver", default="rk4", help="ODE method: rk4 (classic, default), dopri5, ...")
    t.add_argument("--float64", action="store_true", help="train in float64 (default: float32)")
    t.add_argument("--precision", choices=("float32", "bfloat16"), default="float32",
                   help="float32 (default) or bfloat16: mixed precision, the hidden layers' "
                        "matrix products in bfloat16, all else float32 (faster on CPUs with "
                        "AMX and on GPUs)")
    t.add_argument("--compile", action="store_true",
                   help="train through torch.compile of the vector field (faster per update "
                        "after a one-off compilation of ~15-30 s; needs a C++ compiler on CPU)")
    t.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    t.add_argument("--out", metavar="DIR", help="run folder (default: runs/TASK-MODEL-nN-sSEED)")
    t.add_argument("--resume", action="store_true",
                   help="continue from the run folder's last checkpoint (every 10 epochs) when "
                        "it holds one of the same config")
    t.add_argument("--force", action="store_true",
                   help="replace the run in --out when it is of another config, or finished")
    t.add_argument("--no-evaluate", action="store_true", help="skip the evaluation")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_train)

    e = sub.add_parser("evaluate", help="score a trained run; writes RUN_DIR/metrics.json",
                       description="Train / test / prediction errors per trajectory (mean, std), "
                                   "energy along predictions, unseen initial conditions and "
                                   "controls, learned M^-1, V, g against the truth.")
    e.add_argument("run", metavar="RUN_DIR", help="a folder written by 'symoden-bench train'")
    e.add_argument("--solver", help="ODE method for the rollouts (default: the run's)")
    e.set_defaults(func=_evaluate)

    from symoden_bench import control
    c = sub.add_parser(
        "control", help="energy-shaping control of a paper scenario in MuJoCo (+ plot, video)",
        description="Synthesise the energy-shaping controller of a scenario from the analytic "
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

    b = sub.add_parser(
        "bench", help="speed benchmarks (pytest-benchmark), printed as a readable table",
        description="Run the pytest-benchmark files of tests/benchmarks/: training updates of "
                    "the fast path against the reference method (the paper's public code's way), "
                    "matrix-multiply FLOP/s of this machine, model evaluations, ground-truth "
                    "generation, rendering and control. Results are saved the pytest-benchmark "
                    "way (--save), and a later run can be compared with a saved one (--compare), "
                    "failing on a regression threshold (--fail-on).")
    b.add_argument("--only", action="append", choices=list(_BENCH_FILES),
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

    pr = sub.add_parser(
        "profile", help="where one training update's time goes, by kind of operation",
        description="Time every operation of one training update at the paper's settings (one "
                    "control group's windows, a fresh model), grouped by kind: wide and thin "
                    "matrix products (with their achieved GFLOP/s), large and small other "
                    "operations, and the time outside operations (Python, autograd). CPU.")
    pr.add_argument("--task", required=True, choices=tasks.names(True), metavar="TASK",
                    help=f"one of: {', '.join(tasks.names(True))}")
    pr.add_argument("--model", default="symoden", choices=models.names(), metavar="FAMILY",
                    help=f"one of: {', '.join(models.names())} (default: symoden)")
    pr.add_argument("--precision", choices=("float32", "bfloat16"), default="float32",
                    help="float32 (default) or bfloat16 mixed precision")
    pr.add_argument("--repeats", type=_count(1), default=3,
                    help="updates timed (default: 3, after 2 of warm-up)")
    pr.add_argument("--threads", type=_count(1), help="torch threads (default: torch's)")
    pr.add_argument("--top", type=_count(0), default=12,
                    help="operations listed by time (default: 12)")
    pr.set_defaults(func=_profile)

    from symoden_bench.controllers import bench as control_bench
    c = sub.add_parser("control-bench", help="closed-loop control benchmark of every family's "
                       "model (results.json, report)")
    c.description = ("Every family's learned model drives the true MuJoCo system through each "
                     "controller that can use it (energy swing-up + LQR catch, MPPI, energy "
                     "shaping), N seeded initial states per cell, the true model as the ceiling. "
                     "Writes DIR/results.json, DIR/cells.json and the report DIR/report.md.")
    c.add_argument("--scenarios", nargs="+", metavar="NAME",
                   help=f"default: all of {', '.join(control_bench.SCENARIOS)}")
    c.add_argument("--families", nargs="+", metavar="FAMILY",
                   help=f"default: each scenario's ({', '.join(control_bench.FAMILIES)})")
    c.add_argument("--controllers", nargs="+", metavar="NAME",
                   help=f"default: each scenario's ({', '.join(control_bench.CONTROLLERS)})")
    c.add_argument("--n", type=_count(1), default=control_bench.N_DEFAULT,
                   help=f"initial states per cell (default: {control_bench.N_DEFAULT})")
    c.add_argument("--store", default=control_bench.REFERENCE_STORE, metavar="DIR",
                   help=f"results store of the models, its seed-0 runs (default: "
                        f"{control_bench.REFERENCE_STORE})")
    c.add_argument("--runs", nargs="+", metavar="RUN_DIR",
                   help="run folders whose models replace the store's of their (task, family)")
    c.add_argument("--no-video", action="store_true", help="no video grid")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder")
    c.set_defaults(func=_control_bench)

    r = sub.add_parser("render", help="video of a ground-truth test trajectory (+ a model's ghost)",
                       description="Render a test trajectory of a task from MuJoCo off-screen, "
                                   "optionally with a trained model's open-loop prediction as a "
                                   "translucent ghost.")
    r.add_argument("--task", required=True, choices=tasks.names(True), metavar="TASK")
    r.add_argument("--run", metavar="RUN_DIR", help="draw this run's prediction as a ghost")
    r.add_argument("--index", type=int, default=0, help="test trajectory (default: 0)")
    r.add_argument("--steps", type=_count(1), help="steps of dt (default: the prediction length)")
    r.add_argument("--out", required=True, metavar="FILE", help="video file (.mp4 or .gif)")
    r.set_defaults(func=_render)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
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
