"""The arguments of each ``symoden-bench`` command, and their types."""

from __future__ import annotations

import argparse

from symoden_bench.cli import commands


def _batch(text: str):
    if text in ("group", "full"):
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(
            f"expected 'group', 'full' or a positive size, got {text!r}")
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


def _task(text: str) -> str:
    from symoden_bench import tasks
    try:
        return tasks.get(text).name
    except KeyError as e:
        raise argparse.ArgumentTypeError(e.args[0]) from None


def _task_and_family(sp, family=None) -> None:
    """Add ``--task`` (required) and, with ``family`` (True: required; a name: its default),
    ``--model``."""
    from symoden_bench import models, tasks
    sp.add_argument("--task", required=True, type=_task, metavar="TASK",
                    help=f"one of: {', '.join(tasks.names(True))}; or TASK+CONDITION, a "
                         f"condition of {', '.join(tasks.conditions())}")
    if family:
        default = None if family is True else family
        sp.add_argument("--model", required=default is None, default=default, metavar="FAMILY",
                        help=f"one of: {', '.join(models.names())}, or module:Class"
                        + (f" (default: {default})" if default else ""))


def run(rn) -> None:
    from symoden_bench import sweep
    rn.description = ("Expand a preset into runs (task x family x size x horizon x seed), train "
                      "and score each into its own folder of the results store, resume where an "
                      "earlier call stopped (finished runs are skipped), and write the report. "
                      "Presets: " + ", ".join(sweep.names()) + " (or a path to a .toml file).")
    rn.add_argument("preset", metavar="PRESET",
                    help=f"one of {', '.join(sweep.names())}, or FILE.toml")
    rn.add_argument("--out", metavar="DIR", help="results store (default: results/PRESET)")
    rn.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a preset value, e.g. train.epochs=200 (repeatable)")
    rn.add_argument("--tasks", type=_names, metavar="A,B", help="only these tasks")
    rn.add_argument("--models", type=_names, metavar="A,B",
                    help="only these families (names, or module:Class)")
    rn.add_argument("--force", action="store_true",
                    help=f"run a grid of more than {10_000:,} runs")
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
    rn.set_defaults(func=commands.run)


def report(rp) -> None:
    rp.description = ("Tables beside the paper's numbers, figures, runs, provenance: report.md, "
                      "report.html (self-contained), results.csv, results.json.")
    rp.add_argument("results", metavar="RESULTS_DIR", help="a results store ('run' writes one)")
    rp.add_argument("--out", metavar="DIR", help="report folder (default: RESULTS_DIR/report)")
    rp.add_argument("--force", action="store_true",
                    help="write into a folder that holds files other than a report")
    rp.add_argument("--no-video", action="store_true",
                    help="no video grids of the store's control cells (they take a minute each)")
    rp.set_defaults(func=commands.report)


def score(sc) -> None:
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
    sc.add_argument("--replace", action="store_true",
                    help="replace the store's entry of the same name, task, size and data seed")
    sc.set_defaults(func=commands.score)


def data(d) -> None:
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
    d.set_defaults(func=commands.data)


def train(t) -> None:
    from symoden_bench.runspec import SCHEDULES, TrainConfig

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
    t.set_defaults(func=commands.train)


def evaluate(e) -> None:
    e.description = ("Train / test / prediction errors per trajectory (mean, std), energy along "
                     "predictions, unseen initial conditions and controls, learned M^-1, V, g "
                     "against the truth. Writes RUN_DIR/metrics.json and evaluation.png; a run "
                     "of a results store, or one evaluated with another --solver than its own, "
                     "keeps them, and gets metrics-SOLVER.json and evaluation-SOLVER.png beside.")
    e.add_argument("run", metavar="RUN_DIR", help="a folder written by 'symoden-bench train'")
    e.add_argument("--solver", help="ODE method for the rollouts (default: the run's)")
    e.set_defaults(func=commands.evaluate)


def control(c) -> None:
    from symoden_bench.closedloop import scenarios
    paper = {scenarios.SCENARIOS[n].model_task: n for n in scenarios.tagged("paper")}
    c.description = ("Run a control scenario once, from its start without perturbation, on the "
                     "MJCF system: its default controller (or --controller) built from the "
                     "analytic model, or from a trained model (--run). Exit status 0 when the "
                     "target is reached and held over the episode's last second.")
    which = c.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", choices=list(scenarios.SCENARIOS), metavar="NAME",
                       help=f"one of: {', '.join(scenarios.SCENARIOS)}")
    which.add_argument("--task", choices=list(paper), metavar="TASK",
                       help="the paper scenario of a task: " + ", ".join(
                           f"{k} -> {v}" for k, v in paper.items()))
    c.add_argument("--run", metavar="RUN_DIR", help="a trained run of the scenario's task")
    c.add_argument("--controller", metavar="NAME",
                   help="one of the scenario's controllers (default: its first)")
    c.add_argument("--K-d", type=float, dest="K_d",
                   help="energy shaping's damping on the model's momentum p = M dq/dt, 1/s "
                        "(default: the scenario's, in docs/control.md; the same for any scale "
                        "beta of a learned model)")
    c.add_argument("--video", metavar="FILE", help="write a video (.mp4 or .gif)")
    c.add_argument("--ghost", action="store_true",
                   help="in the video, the learned model's open-loop prediction as a ghost")
    c.add_argument("--plot", metavar="FILE", help="write the states and controls (.png)")
    c.set_defaults(func=commands.control)


def control_bench(c) -> None:
    from symoden_bench.closedloop import cells, scenarios
    c.description = ("Every family's learned model drives the true MuJoCo system through each "
                     "controller that can use it (energy swing-up + LQR catch, MPPI + LQR catch, "
                     "energy shaping), N seeded initial states per cell, the true model as the "
                     "ceiling; each cell counts the episodes that reached and that held the "
                     "target. Each cell is a record of the results store DIR (created where "
                     "new; a store of training runs takes cells too), naming its model run, the "
                     "model file's SHA-256 and the code commit; then the store's report, "
                     "DIR/report/report.md. Stopped, the same command resumes: the cells done "
                     "are kept.")
    c.add_argument("--scenarios", nargs="+", metavar="NAME",
                   help=f"scenario names or tags ({', '.join(scenarios.tags())}); default: every scenario "
                        f"({', '.join(scenarios.SCENARIOS)}). A robustness scenario runs each "
                        f"family's best controller on its nominal scenario in the --out store "
                        f"(every controller where it has none)")
    c.add_argument("--families", nargs="+", metavar="FAMILY",
                   help=f"default: each scenario's ({', '.join(cells.FAMILIES)})")
    c.add_argument("--controllers", nargs="+", metavar="NAME",
                   help="default: each scenario's (energy-shaping, swingup-lqr, mppi-lqr)")
    c.add_argument("--n", type=_count(1), default=cells.N_DEFAULT,
                   help=f"initial states per cell (default: {cells.N_DEFAULT})")
    c.add_argument("--store", default=cells.REFERENCE_STORE, metavar="DIR",
                   help=f"results store of the models, its seed-0 runs (default: "
                        f"{cells.REFERENCE_STORE})")
    c.add_argument("--runs", nargs="+", metavar="RUN_DIR",
                   help="run folders whose models replace the store's of their (task, family)")
    c.add_argument("--workers", type=_count(1), default=1, metavar="K",
                   help="cells run at once, one process and one thread each (default: 1)")
    c.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray, as 'run'")
    c.add_argument("--address", help="Ray cluster address (default: start Ray locally)")
    c.add_argument("--no-video", action="store_true", help="no video grids in the report")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.add_argument("--out", required=True, metavar="DIR", help="the results store of the cells")
    c.set_defaults(func=commands.control_bench)


def sac(c) -> None:
    from symoden_bench.closedloop import scenarios
    from symoden_bench.closedloop.sac import STEPS
    swingups = scenarios.tagged("swingup")
    c.description = ("Train Stable-Baselines3's SAC on a swing-up scenario's gymnasium id (its "
                     "actuator limit, episode length and reward) into a new folder: the "
                     "control benchmark's model-free row, scored as every other cell "
                     "(control-bench finds it in docs/results/sac/SCENARIO).")
    c.add_argument("--scenario", required=True, choices=swingups, metavar="NAME",
                   help=f"one of: {', '.join(swingups)}")
    c.add_argument("--steps", type=_count(1), default=STEPS,
                   help=f"environment steps of training (default and most: {STEPS})")
    c.add_argument("--seed", type=_count(0), default=0, help="seed (default: 0)")
    c.add_argument("--out", required=True, metavar="DIR", help="a new or empty folder")
    c.set_defaults(func=commands.sac)


def families(f) -> None:
    f.description = ("Every model family this installation can run: the built-in ones, those "
                     "installed under the entry-point group symoden_bench.families, and any given "
                     "as module:Class; with the tasks each supports and what it exposes (what the "
                     "controllers and the learned-function metrics can read).")
    f.add_argument("extra", nargs="*", metavar="MODULE:CLASS",
                   help="also check and list these families, not installed")
    f.set_defaults(func=commands.families)


def bench(b) -> None:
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
    b.set_defaults(func=commands.bench)


def profile(pr) -> None:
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
    pr.set_defaults(func=commands.profile)


def render(r) -> None:
    from symoden_bench import tasks
    r.description = ("Render a test trajectory of a task from MuJoCo off-screen, optionally with "
                     "a trained model's open-loop prediction as a translucent ghost.")
    r.add_argument("--task", required=True, type=_task, metavar="TASK",
                   help=f"one of: {', '.join(tasks.names(True))}, or TASK+CONDITION")
    r.add_argument("--run", metavar="RUN_DIR", help="draw this run's prediction as a ghost")
    r.add_argument("--index", type=int, default=0, help="test trajectory (default: 0)")
    r.add_argument("--steps", type=_count(1), help="steps of dt (default: the prediction length)")
    r.add_argument("--out", required=True, metavar="FILE", help="video file (.mp4 or .gif)")
    r.set_defaults(func=commands.render)


# command -> (its line in --help, what adds its arguments): a command's arguments, and what
