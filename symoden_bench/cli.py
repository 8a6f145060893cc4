"""The ``symoden-bench`` command line."""

from __future__ import annotations

import argparse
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
    print(f"datasets: {len(chosen)} tasks, {args.n_train} training initial conditions, "
          f"seed {args.seed}, cache {args.cache_dir or data.default_cache_dir()}")
    for task in chosen:
        path = data.cache_path(task, args.n_train, args.seed, args.cache_dir)
        cached = path.exists() and not args.refresh
        t0 = time.perf_counter()
        ds = data.load(task, args.n_train, args.seed, args.cache_dir, refresh=args.refresh,
                       progress=not args.quiet)
        how = "read from cache" if cached else "generated"
        print(f"\n{ds.summary()}\n  {how} in {time.perf_counter() - t0:.2f} s")
    print(f"\n{len(chosen)} datasets ready in {args.cache_dir or data.default_cache_dir()}")
    return 0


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
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
