"""The speed benchmarks of ``tests/benchmarks/`` (pytest-benchmark), run from a source checkout
and printed as a readable table (``symoden-bench bench``).

    >>> from symoden_bench import bench
    >>> rc = bench.run(["training"], save="mine")       # prints the table; pytest's exit status
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
"""The source checkout whose ``tests/benchmarks/`` the benchmarks are read from."""

FILES = {"training": "test_bench_training.py", "convergence": "test_bench_convergence.py",
         "models": "test_bench_models.py", "simulate": "test_bench_simulate.py",
         "control": "test_bench_control.py"}
"""The groups of benchmarks, by name, and their files."""

DEFAULT = tuple(k for k in FILES if k != "convergence")
"""The groups run by default: all but convergence (the time to the paper's error, an hour or more
on a CPU)."""


def table(results: dict) -> str:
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


def run(only=DEFAULT, *, k: str | None = None, save: str | None = None,
        compare: str | None = None, fail_on: str | None = None, storage=None) -> int:
    """Run the benchmark groups ``only`` (pytest ``-k`` expression ``k``), print their `table`,
    and return pytest's exit status. ``save``: save the results as that name under ``storage``
    (default: docs/benchmarks of the checkout); ``compare``: compare with the latest saved run
    ("") or run number ``compare``, failing on the regression threshold ``fail_on`` (e.g.
    ``mean:10%``). Outside a source checkout it says so and returns 2."""
    bench_dir = ROOT / "tests" / "benchmarks"
    if not bench_dir.is_dir():
        print("error: 'bench' needs the source checkout: the benchmark files live in "
              "tests/benchmarks/ of the repository (pip install -e .)", file=sys.stderr)
        return 2
    files = [str(bench_dir / FILES[name]) for name in only]
    storage = Path(storage or ROOT / "docs" / "benchmarks").resolve()
    with tempfile.TemporaryDirectory() as tmp:
        out_json = Path(tmp) / "bench.json"
        cmd = [sys.executable, "-m", "pytest", *files, "-q", "-p", "no:cacheprovider",
               "--benchmark-enable", "--benchmark-only", f"--benchmark-json={out_json}",
               f"--benchmark-storage=file://{storage}", "--benchmark-columns=mean,stddev,rounds"]
        if save:
            cmd.append(f"--benchmark-save={save}")
        if compare is not None:
            cmd.append("--benchmark-compare" + (f"={compare}" if compare else ""))
            if fail_on:
                cmd.append(f"--benchmark-compare-fail={fail_on}")
        if k:
            cmd += ["-k", k]
        cmd += ["-m", "slow or not slow"]            # the slow-marked ones too (compiled)
        try:
            import pygal  # noqa: F401
            cmd.append(f"--benchmark-histogram={storage / 'histogram'}")
        except ImportError:
            pass
        rc = subprocess.run(cmd, cwd=ROOT).returncode
        if out_json.exists():
            print(table(json.loads(out_json.read_text())))
    if save:
        print(f"\nsaved under {storage}; compare a later run with "
              f"'symoden-bench bench --compare --fail-on mean:10%'")
    return rc
