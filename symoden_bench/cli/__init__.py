"""The ``symoden-bench`` command line: `arguments` parses, `commands` runs and prints."""

from __future__ import annotations

import argparse
import sys

from symoden_bench.cli import arguments


# command -> (its line in --help, what adds its arguments): a command's arguments, and what
# they import (torch, MuJoCo), are built only when that command runs
_COMMANDS = {
    "run": ("run a benchmark preset (sweep of trainings), then write its report", arguments.run),
    "report": ("write the report of a results store", arguments.report),
    "score": ("score your own model or predictions on a task's frozen dataset", arguments.score),
    "data": ("generate (or read from the cache) the datasets of the paper's tasks", arguments.data),
    "train": ("train one model family on one task, then evaluate it", arguments.train),
    "evaluate": ("score a trained run: RUN_DIR/metrics.json (in a store: beside the record)",
                 arguments.evaluate),
    "control": ("run a control scenario once in MuJoCo (+ plot, video)", arguments.control),
    "control-bench": ("closed-loop control benchmark of every family's model (results.json, "
                      "report)", arguments.control_bench),
    "sac": ("train the model-free reference (Stable-Baselines3 SAC) on a swing-up scenario",
            arguments.sac),
    "families": ("list the model families, built in and installed: tasks, what each exposes",
                 arguments.families),
    "bench": ("speed benchmarks (pytest-benchmark), printed as a readable table", arguments.bench),
    "profile": ("where one training update's time goes, by kind of operation", arguments.profile),
    "render": ("video of a ground-truth test trajectory (+ a model's ghost)", arguments.render),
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
    except (ValueError, RuntimeError, OSError, ArithmeticError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)        # an optional package not installed, too
        return 1
    except MemoryError as e:
        print(f"error: out of memory{': ' + str(e) if str(e) else ''} (ask for less: fewer "
              f"initial conditions, steps or runs at once)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
