"""What a number needs to be traced and rerun: the code (git commit, package version), every
dependency's version, the machine (CPU, device, threads) and the determinism settings."""

from __future__ import annotations

import os
import platform
import re
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path


def cores() -> int:
    """The CPU cores this process may run on (its affinity, where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


@lru_cache(maxsize=1)
def code() -> dict:
    """The package version and, in a git checkout, the commit and whether the tree is dirty."""
    from symoden_bench import __version__
    root = Path(__file__).resolve().parent.parent
    out = {"symoden_bench": __version__, "git_commit": None, "git_dirty": None}
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=10)
        if commit.returncode == 0:
            out["git_commit"] = commit.stdout.strip()
            status = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                     "--untracked-files=no"], capture_output=True, text=True,
                                    timeout=10)
            out["git_dirty"] = bool(status.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return out


@lru_cache(maxsize=1)
def dependencies() -> dict:
    """Installed versions of symoden-bench's requirements (extras included) and of their
    requirements, transitively; plus Python's."""
    seen: dict[str, str] = {}
    todo = ["symoden-bench"]
    while todo:
        name = todo.pop()
        key = re.sub(r"[-_.]+", "-", name).lower()
        if key in seen:
            continue
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue
        seen[key] = dist.version
        for req in dist.requires or []:
            todo.append(re.match(r"[A-Za-z0-9_.\-]+", req).group(0))
    seen.pop("symoden-bench", None)
    return {"python": platform.python_version(), **dict(sorted(seen.items()))}


def machine(device: str = "cpu") -> dict:
    """The machine a run ran on: platform, CPU, cores, device (with the GPU's name), threads,
    and torch's determinism settings."""
    import torch
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    out = {"platform": platform.platform(), "cpu": cpu, "cores": cores(), "device": device,
           "torch_threads": torch.get_num_threads(),
           "deterministic_algorithms": torch.are_deterministic_algorithms_enabled(),
           "float32_matmul_precision": torch.get_float32_matmul_precision()}
    if device.startswith("cuda") and torch.cuda.is_available():
        out["gpu"] = torch.cuda.get_device_name(torch.device(device))
        out["cudnn_deterministic"] = torch.backends.cudnn.deterministic
    return out


def record(device: str = "cpu") -> dict:
    """Everything above, as one JSON-able dict."""
    return {"code": code(), "machine": machine(device), "dependencies": dependencies()}
