"""Datasets of the six tasks: generated with MuJoCo, split as the paper, cached on disk.

    >>> from symoden_bench import data, tasks
    >>> ds = data.load(tasks.get("pendulum-embed"), n_train=64)
    >>> ds.train.x.shape, ds.train.u.shape          # (controls x initial conditions, points, obs)
    ((320, 20, 3), (320, 1))
    >>> w = ds.train.windows(tau=3)                  # x[i] -> x[i+1..i+3]
    >>> w.x.shape                                    # (320 * 17, 4, 3)

Splits (the paper's, docs/paper.md):
- ``train``: ``n_train`` initial conditions x every control, ``task.points`` points each;
- ``test``: ``task.n_test`` other initial conditions (their own seeded stream, the same whatever
  ``n_train``) x every control;
- ``prediction``: the training initial conditions, u = 0, ``task.prediction_points`` points.
Rows are control-major: row ``c * n_ic + i`` is control ``c`` from initial condition ``i``.
Training initial conditions are a prefix of one stream, so a smaller set is nested in a larger one.

A dataset is cached under a key that hashes everything that determines its bytes (the task's spec,
sizes, seed, the MJCF files, the MuJoCo version, this module's format); each file carries a SHA-256
of its arrays, checked on load: a corrupt file is regenerated, never used.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from symoden_bench import systems, tasks
from symoden_bench.tasks import Task
from symoden_bench._io import atomic_path

__all__ = ["Dataset", "Split", "Windows", "CacheError", "SPLITS", "MAX_N_TRAIN", "MAX_SEED",
           "generate", "load", "cache_key", "cache_path", "default_cache_dir",
           "observation_noise"]

FORMAT = 1
"""Version of the generation procedure and file layout; bump it when either changes."""

MIN_STREAM = 1024
"""Training initial conditions are drawn as (at least) this many rows of one stream and the first
``n_train`` kept: every size up to it is nested in every larger one."""

TRAIN_STREAM, TEST_STREAM, NOISE_STREAM = 0, 1, 2
SPLITS = ("train", "test", "prediction")
_ARRAYS = ("x", "u", "q", "v")


class CacheError(RuntimeError):
    """A cache file or folder cannot be read or written (permissions, a folder in its place)."""


@dataclass(frozen=True)
class Windows:
    """Training windows of horizon tau: ``x[:, 0]`` is a state, ``x[:, 1:]`` the tau that follow.

    x: (N, tau + 1, obs_dim); u: (N, nu); group: (N,) index of the control, N control-major.
    """

    x: np.ndarray
    u: np.ndarray
    group: np.ndarray


@dataclass(frozen=True)
class Split:
    """One split: observations x (B, T, obs_dim), controls u (B, nu), the states q, v (B, T, nq)
    behind them, and the sample times t (T,) in s. B = n_controls x n_ic, control-major."""

    name: str
    x: np.ndarray
    u: np.ndarray
    q: np.ndarray
    v: np.ndarray
    t: np.ndarray
    n_ic: int

    @property
    def n_controls(self) -> int:
        return len(self.x) // self.n_ic

    def group(self, c: int) -> slice:
        """Rows of control ``c``."""
        return slice(c * self.n_ic, (c + 1) * self.n_ic)

    def windows(self, tau: int) -> Windows:
        """Every window x[i] -> x[i+1..i+tau] of every trajectory (T - tau per trajectory)."""
        B, T, _ = self.x.shape
        if not 1 <= tau < T:
            raise ValueError(f"tau must be in 1..{T - 1} for trajectories of {T} points, got {tau}")
        idx = np.arange(T - tau)[:, None] + np.arange(tau + 1)[None, :]       # (W, tau + 1)
        x = self.x[:, idx].reshape(B * (T - tau), tau + 1, -1)
        u = np.repeat(self.u, T - tau, axis=0)
        group = np.repeat(np.arange(B) // self.n_ic, T - tau)
        return Windows(x=x, u=u, group=group)


@dataclass(frozen=True)
class Dataset:
    """The train, test and prediction splits of one task, size and seed."""

    task: Task
    n_train: int
    seed: int
    train: Split
    test: Split
    prediction: Split
    key: str
    sha256: str = ""
    path: Path | None = field(default=None, compare=False)

    @property
    def name(self) -> str:
        """The data's versioned name, e.g. ``pendulum-embed-v1``."""
        return self.task.id

    def splits(self) -> dict[str, Split]:
        return {"train": self.train, "test": self.test, "prediction": self.prediction}

    def provenance(self) -> dict:
        """What a result must record to name the data it was measured on."""
        return {"dataset": self.name, "format": FORMAT, "n_train": self.n_train,
                "seed": self.seed, "key": self.key, "sha256": self.sha256}

    def summary(self) -> str:
        rows = [f"{self.name}  (paper task {self.task.paper_task}: {self.task.description})"]
        for s in self.splits().values():
            rows.append(f"  {s.name:<10} x {str(s.x.shape):<15} u {str(s.u.shape):<9} "
                        f"{s.n_ic} initial conditions x {s.n_controls} controls")
        rows.append(f"  sha256 {self.sha256[:16]}  key {self.key[:16]}"
                    + (f"  {self.path}" if self.path else ""))
        return "\n".join(rows)


# --- generation ------------------------------------------------------------------------------
def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream,)))


def _rollouts(task: Task, q0, v0, controls, points: int, name: str, progress) -> Split:
    """Every initial state under every control (control-major), ``points`` samples each."""
    n_ic = len(q0)
    u = np.repeat(np.asarray(controls, dtype=np.float64), n_ic, axis=0)
    q, v = task.sys.simulate(np.tile(q0, (len(controls), 1)), np.tile(v0, (len(controls), 1)), u,
                             steps=points - 1, dt=task.dt)
    if progress is not None:
        progress.update(1)
    return Split(name=name, x=task.observe(q, v), u=u, q=q, v=v,
                 t=task.dt * np.arange(points), n_ic=n_ic)


def generate(task: Task | str, n_train: int = 64, seed: int = 0, progress=None) -> Dataset:
    """Generate the dataset (no cache). ``progress``: a tqdm-like bar advanced once per split."""
    task = tasks.get(task)
    _check_sizes(n_train, seed)
    q_tr, v_tr = task.sample_initial(_rng(seed, TRAIN_STREAM), max(n_train, MIN_STREAM))
    q_tr, v_tr = q_tr[:n_train], v_tr[:n_train]
    q_te, v_te = task.sample_initial(_rng(seed, TEST_STREAM), task.n_test)
    zero = [(0.0,) * task.nu]
    train = _rollouts(task, q_tr, v_tr, task.controls, task.points, "train", progress)
    if task.condition is not None and task.condition.noise:
        train = observation_noise(task, train, task.condition.noise, _rng(seed, NOISE_STREAM))
    test = _rollouts(task, q_te, v_te, task.controls, task.points, "test", progress)
    pred = _rollouts(task, q_tr, v_tr, zero, task.prediction_points, "prediction", progress)
    return Dataset(task=task, n_train=n_train, seed=seed, train=train, test=test, prediction=pred,
                   key=cache_key(task, n_train, seed), sha256=_checksum(train, test, pred))


def observation_noise(task: Task | str, split: Split, level: float, rng) -> Split:
    """``split`` with Gaussian noise on its observations x: per coordinate of (q, v) (of (q, p)
    for (q, p) data), standard deviation ``level`` times that coordinate's over the split (angles
    wrapped to (-pi, pi] first); angles are perturbed as angles and embedded again, so that each
    (cos, sin) pair stays on the circle. Its q and v stay the true states."""
    task = tasks.get(task)
    nq = task.nq
    if task.observation == "qp":
        z = split.x
    else:
        q = split.q.copy()
        for i in task.sys.angles:
            q[..., i] = np.pi - (np.pi - q[..., i]) % (2 * np.pi)
        z = np.concatenate([q, split.v], axis=-1)
    sigma = level * z.reshape(-1, z.shape[-1]).std(axis=0)
    noisy = z + sigma * rng.standard_normal(z.shape)
    x = noisy if task.observation == "qp" else task.observe(noisy[..., :nq], noisy[..., nq:])
    return dataclasses.replace(split, x=x)


MAX_N_TRAIN = 100_000
"""The most training initial conditions a dataset may have (the paper's largest is 1024; 10^5 of
the cartpole-fa task already take ~2 GB)."""
MAX_SEED = 2**32 - 1
"""The largest seed (torch and numpy both take it; torch refuses beyond 2^64)."""


def _check_sizes(n_train, seed):
    for label, value, least, most in (("n_train", n_train, 1, MAX_N_TRAIN),
                                      ("seed", seed, 0, MAX_SEED)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
                not least <= value <= most:
            raise ValueError(f"{label} must be an integer >= {least} and <= {most}, got {value!r}")


def cache_key(task: Task | str, n_train: int, seed: int) -> str:
    """SHA-256 of everything that determines the dataset's bytes."""
    task = tasks.get(task)
    h = hashlib.sha256()
    h.update(json.dumps({"format": FORMAT, "min_stream": MIN_STREAM, "task": task.spec(),
                         "n_train": int(n_train), "seed": int(seed),
                         "mujoco": mujoco.__version__}, sort_keys=True).encode())
    for f in sorted(systems.mjcf_files(task.sys.xml_path)):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _checksum(*splits: Split) -> str:
    h = hashlib.sha256()
    for s in splits:
        for a in (*(getattr(s, n) for n in _ARRAYS), s.t):
            h.update(f"{s.name}:{a.dtype.str}:{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# --- cache -----------------------------------------------------------------------------------
def default_cache_dir() -> Path:
    """``$SYMODEN_BENCH_CACHE``, else ``$XDG_CACHE_HOME/symoden-bench``, else
    ``~/.cache/symoden-bench``."""
    if os.environ.get("SYMODEN_BENCH_CACHE"):
        return Path(os.environ["SYMODEN_BENCH_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "symoden-bench"


def cache_path(task: Task | str, n_train: int, seed: int, cache_dir=None) -> Path:
    """Where the cache keeps the dataset of ``task``, ``n_train``, ``seed``."""
    task = tasks.get(task)
    _check_sizes(n_train, seed)
    key = cache_key(task, n_train, seed)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return folder / f"{task.id}-n{n_train}-s{seed}-{key[:16]}.npz"


def load(task: Task | str, n_train: int = 64, seed: int = 0, cache_dir=None, *,
         refresh: bool = False, progress: bool = False) -> Dataset:
    """The dataset from the cache, generated and cached if absent, stale or corrupt.

    ``refresh`` regenerates it whatever the cache holds; ``progress`` shows a progress bar.
    """
    task = tasks.get(task)
    _check_sizes(n_train, seed)
    path = cache_path(task, n_train, seed, cache_dir)
    if path.exists() and not refresh:
        try:
            return _read(path, task, n_train, seed)
        except _Corrupt as e:
            warnings.warn(f"corrupt cache file {path} ({e}): regenerating it", stacklevel=2)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(SPLITS), desc=f"generating {task.id}", unit="split", leave=False)
    try:
        ds = generate(task, n_train, seed, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    _write(path, ds)
    return dataclasses.replace(ds, path=path)


class _Corrupt(Exception):
    pass


def _write(path: Path, ds: Dataset) -> None:
    arrays = {f"{s.name}/{n}": getattr(s, n) for s in ds.splits().values() for n in (*_ARRAYS, "t")}
    meta = {"format": FORMAT, "key": ds.key, "sha256": ds.sha256, "dataset": ds.name,
            "n_train": ds.n_train, "seed": ds.seed,
            "n_ic": {s.name: s.n_ic for s in ds.splits().values()}}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)
    except OSError as e:
        raise CacheError(f"cannot write the dataset cache file {path}: {e}") from e


def _read(path: Path, task: Task, n_train: int, seed: int) -> Dataset:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, EOFError, KeyError) as e:
        raise _Corrupt(f"unreadable archive: {e}") from e
    except OSError as e:
        raise CacheError(f"cannot read the dataset cache file {path}: {e}") from e
    try:
        meta = json.loads(arrays.pop("meta").tobytes())
        splits = {name: Split(name=name, **{n: arrays[f"{name}/{n}"] for n in (*_ARRAYS, "t")},
                              n_ic=int(meta["n_ic"][name])) for name in SPLITS}
    except (KeyError, ValueError, TypeError) as e:
        raise _Corrupt(f"missing or malformed content: {e}") from e
    if meta.get("key") != cache_key(task, n_train, seed):
        raise _Corrupt("its key does not match the dataset asked for")
    digest = _checksum(*splits.values())
    if digest != meta.get("sha256"):
        raise _Corrupt(f"checksum mismatch: {digest[:16]} != {str(meta.get('sha256'))[:16]}")
    return Dataset(task=task, n_train=n_train, seed=seed, key=meta["key"], sha256=digest,
                   path=path, **splits)
