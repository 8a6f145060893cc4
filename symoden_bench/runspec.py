"""The run specification: a training run's config (`TrainConfig`), a run of a sweep (`RunSpec`),
a cell of the control benchmark (`CellSpec`) and their ids, built and parsed here; without torch,
so that the results store can name and check records without it.

    >>> from symoden_bench.runspec import RunSpec, TrainConfig, parse_run_id
    >>> spec = RunSpec(TrainConfig(task="pendulum-embed", model="symoden", epochs=1000))
    >>> spec.id
    'pendulum-embed.symoden.n64.tau3.s0.1090dece'
    >>> parse_run_id(spec.id)["n_train"]
    64

`TrainConfig.resolved` checks a config against the tasks, the families and the machine: it
imports them (and torch) when called.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
from dataclasses import dataclass, field

from symoden_bench import paper

SCHEDULES = ("constant", "cosine")
"""The learning-rate schedules (`TrainConfig.schedule`)."""

DTYPES = ("float32", "float64", "bfloat16")
"""The weights' dtypes (`TrainConfig.dtype`); ``bfloat16`` is mixed precision."""

MAX_WIDTH = 65536
"""The widest hidden layer an ``arch`` override may ask for."""


@dataclass
class TrainConfig:
    """Everything that defines a training run (saved as ``config.json`` with it).

    lr, weight_decay: None takes the paper's per-task value (lr 1e-3 on tasks 1, 2 and 1e-4 on
    3-6; weight decay 1e-4, 5e-5 on the acrobots). batch: ``"group"``, ``"full"`` or a size.
    schedule: ``"constant"`` (the paper's) or ``"cosine"`` (lr decays to lr / 100 over the run,
    by update). dtype: ``"float32"``, ``"float64"``, or ``"bfloat16"``: mixed precision (the
    hidden layers' matrix products in bfloat16, all else float32; evaluation is float32).
    compile: train through ``torch.compile`` of the vector field (fuses its elementwise work; a
    one-off compilation of ~15-30 s on a CPU, which needs a C++ compiler). arch: overrides of the
    family's preset widths, e.g. ``{"V": [64, 64]}``.
    """

    task: str = "pendulum-embed"
    model: str = "symoden"
    n_train: int = 64
    data_seed: int = 0
    seed: int = 0
    tau: int = 3
    epochs: int = 1000
    batch: str | int = "group"
    schedule: str = "constant"
    lr: float | None = None
    weight_decay: float | None = None
    solver: str = "rk4"
    dtype: str = "float32"
    device: str = "cpu"
    compile: bool = False
    arch: dict = field(default_factory=dict)

    def resolved(self) -> "TrainConfig":
        """A copy with the per-task defaults filled in, checked: raises ValueError (or KeyError
        for unknown names) before any work starts."""
        import torch

        from symoden_bench import data, models, solvers, tasks
        task = tasks.get(self.task)
        family = models.resolve(self.model)                # a name, or 'module:Class'
        cls = models.get(family)
        _check_arch(family, cls, self.arch)
        _check_model(family, task.name, json.dumps(self.arch, sort_keys=True, default=str))
        c = dataclasses.replace(self, task=task.name, model=family)
        if c.lr is None:
            c.lr = paper.learning_rate(task.paper_task)
        if c.weight_decay is None:
            c.weight_decay = paper.weight_decay(task.system)
        problems = []
        for name, least, most in (("n_train", 1, data.MAX_N_TRAIN), ("epochs", 1, 10**9),
                                  ("tau", 1, 10**6), ("data_seed", 0, data.MAX_SEED),
                                  ("seed", 0, data.MAX_SEED)):
            v = getattr(c, name)
            if isinstance(v, bool) or not isinstance(v, int) or not least <= v <= most:
                problems.append(f"{name} must be an integer >= {least} and <= {most}, got {v!r}")
        if cls.fits == "trajectory" and isinstance(c.tau, int) and c.tau >= task.points:
            problems.append(f"tau = {c.tau} needs trajectories longer than the task's "
                            f"{task.points} points (tau <= {task.points - 1})")
        if not (isinstance(c.lr, (int, float)) and 0 < c.lr < 1):
            problems.append(f"lr must be in (0, 1), got {c.lr!r}")
        if not (isinstance(c.weight_decay, (int, float)) and 0 <= c.weight_decay < 1):
            problems.append(f"weight_decay must be in [0, 1), got {c.weight_decay!r}")
        if c.batch not in ("group", "full") and not (isinstance(c.batch, int) and c.batch >= 1):
            problems.append(f"batch must be 'group', 'full' or a positive size, got {c.batch!r}")
        if c.schedule not in SCHEDULES:
            problems.append(f"schedule must be one of {', '.join(SCHEDULES)}, got {c.schedule!r}")
        if c.dtype not in DTYPES:
            problems.append(f"dtype must be one of {', '.join(DTYPES)}, got {c.dtype!r}")
        if c.solver not in solvers.FIXED_STEP and c.solver not in solvers.ADAPTIVE:
            known = ", ".join([*solvers.FIXED_STEP, "dopri5"])
            problems.append(f"solver must be one of {known}, got {c.solver!r}")
        if not isinstance(c.compile, bool):
            problems.append(f"compile must be true or false, got {c.compile!r}")
        elif c.compile and c.device == "cpu" and not _cpp_compiler():
            problems.append("compile = true needs a C++ compiler for torch.compile on a CPU "
                            "(none found: install one, e.g. apt-get install -y g++, or set CXX)")
        try:
            kind = torch.device(c.device).type if isinstance(c.device, str) else None
        except (RuntimeError, TypeError):
            kind = None
        if kind not in ("cpu", "cuda"):
            problems.append(f"device must be cpu, cuda or cuda:N, got {c.device!r}")
        elif kind == "cuda" and not torch.cuda.is_available():
            problems.append(f"device {c.device!r} asked for, but CUDA is not available")
        if problems:
            raise ValueError("bad training config: " + "; ".join(problems))
        return c

    def updates_per_epoch(self) -> int:
        from symoden_bench import models, tasks
        task = tasks.get(self.task)
        n_windows = self._n_windows(task)
        if self.batch == "group":
            return 1 if models.get(self.model).fits == "derivative" else len(task.controls)
        if self.batch == "full":
            return 1
        return math.ceil(n_windows / int(self.batch))

    def _n_windows(self, task) -> int:
        from symoden_bench import models
        if models.get(self.model).fits == "derivative":
            return self.n_train * (task.points - 2)
        return len(task.controls) * self.n_train * (task.points - self.tau)

    @property
    def updates(self) -> int:
        """The optimisation budget: Adam updates in the whole run."""
        return self.epochs * self.updates_per_epoch()


def _check_arch(family: str, cls, arch) -> None:
    """``arch``, checked against the widths family ``cls`` takes: lists of widths in
    1..`MAX_WIDTH`, and ``eps`` (the M^-1 floor) a finite number > 0; raises ValueError."""
    import inspect
    if not isinstance(arch, dict):
        raise ValueError(f"arch must be a table of widths, got {arch!r}")
    known = [n for n in inspect.signature(cls.__init__).parameters
             if n not in ("self", "geometry") and not n.endswith("_fn")]
    for key, value in arch.items():
        if key not in known:
            raise ValueError(f"arch.{family}: unknown key {key!r}; {family} takes "
                             f"{', '.join(known)}")
        if key == "eps":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not (math.isfinite(value) and value > 0):
                raise ValueError(f"arch.{family}.eps must be a finite number > 0, got {value!r}")
        elif isinstance(value, (str, bytes)) or not hasattr(value, "__iter__") or not all(
                isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= MAX_WIDTH
                for w in value):
            raise ValueError(f"arch.{family}.{key} must be a list of widths in 1..{MAX_WIDTH}, "
                             f"got {value!r}")


def _cpp_compiler() -> str | None:
    """The C++ compiler torch.compile's CPU backend would call, if one is installed."""
    import shutil
    names = [os.environ["CXX"]] if os.environ.get("CXX") else ["g++", "clang++", "c++"]
    return next(filter(None, map(shutil.which, names)), None)


@functools.lru_cache(maxsize=256)
def _check_model(family: str, task: str, arch: str) -> None:
    """An unsupported task or a bad arch fails now, once per (family, task, arch) of a grid:
    `symoden_bench.models.check`, on the meta device (building every run's weights made a
    preset's validation cost about 1 s per run)."""
    from symoden_bench import models
    models.check(family, task, **json.loads(arch))


# --- a run of a sweep and its id ----------------------------------------------------------------

def run_id(task: str, model: str, n_train: int, tau: int, seed: int, digest: str) -> str:
    """A run's id: ``task.model.nN.tauT.sS.digest`` (`parse_run_id` reads it back)."""
    return f"{task}.{model}.n{n_train}.tau{tau}.s{seed}.{digest}"


def parse_run_id(run_id: str) -> dict:
    """The settings a run's id names: ``task``, ``model``, ``n_train``, ``tau``, ``seed`` and the
    ``digest`` of everything else; raises ValueError for a string of another shape."""
    task, model, n, tau, seed, digest = run_id.split(".")
    return {"task": task, "model": model, "n_train": int(n[1:]), "tau": int(tau[3:]),
            "seed": int(seed[1:]), "digest": digest}


@dataclass
class RunSpec:
    """One run of a sweep: a training config and whether to evaluate it."""

    config: TrainConfig
    evaluate: bool = True

    @property
    def id(self) -> str:
        """Readable and unique: task, family, size, horizon, seed, and a hash of everything else
        that defines the run (so a changed setting never reuses an old result). Settings at
        their defaults are left out of the hash, so that a setting added in a later version
        leaves the ids of earlier runs as they were."""
        c = self.config
        defaults = dataclasses.asdict(TrainConfig())
        changed = {k: v for k, v in dataclasses.asdict(c).items()
                   if k in ("task", "model") or v != defaults.get(k)}
        blob = json.dumps({"config": changed, "evaluate": self.evaluate}, sort_keys=True)
        digest = hashlib.sha256(blob.encode()).hexdigest()[:8]
        return run_id(c.task, c.model, c.n_train, c.tau, c.seed, digest)

    def to_dict(self) -> dict:
        return {"config": dataclasses.asdict(self.config), "evaluate": self.evaluate}

    @classmethod
    def from_dict(cls, d: dict) -> "RunSpec":
        return cls(TrainConfig(**d["config"]), evaluate=d["evaluate"])


@dataclass(frozen=True)
class CellSpec:
    """One cell of the control benchmark, a record of a results store beside the training runs:
    a (``scenario``, ``family``, ``controller``) over seeds 0 ... n - 1, with everything its
    result depends on besides the code: the scenario's ``settings`` (domain, env_task, options,
    law; the success rule; MPC sizes) and the ``model`` it uses, None for the truth, else
    {"store": the folder of its run (repository-relative where it is in the repository), "run":
    the run folder's name, "sha256": the model file's hash}."""

    scenario: str
    family: str
    controller: str
    n: int
    settings: dict
    model: dict | None = None

    @property
    def id(self) -> str:
        """``SCENARIO.FAMILY.CONTROLLER.nN.DIGEST``, the digest of the whole spec (a changed
        setting or model file is a new cell); a family given as 'module:Class' is named by its
        class."""
        blob = json.dumps(self.to_dict(), sort_keys=True)
        digest = hashlib.sha256(blob.encode()).hexdigest()[:8]
        family = self.family.rpartition(":")[2].rpartition(".")[2]
        return f"{self.scenario}.{family}.{self.controller}.n{self.n}.{digest}"

    def to_dict(self) -> dict:
        return {"cell": dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "CellSpec":
        return cls(**d["cell"])


def is_cell(spec) -> bool:
    """Whether a record's ``spec.json`` content is a control-benchmark cell's."""
    return isinstance(spec, dict) and isinstance(spec.get("cell"), dict)


def run_id_of(spec) -> str | None:
    """The id a record's ``spec.json`` content hashes to (a run's or a cell's), or None if it
    is neither."""
    try:
        return CellSpec.from_dict(spec).id if is_cell(spec) else RunSpec.from_dict(spec).id
    except (TypeError, KeyError, AttributeError):
        return None


def external_id(task: str, name: str, n_train: int, data_seed: int = 0) -> str:
    """The run id of an external model's entry: one per task, name, training size and data
    seed."""
    return f"{task}.{name}.n{n_train}.d{data_seed}.external"
