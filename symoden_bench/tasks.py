"""The six tasks of the SymODEN paper (four in the main text, two fully actuated in its appendix),
by name and version.

    >>> from symoden_bench import tasks
    >>> task = tasks.get("pendulum-embed")          # or "pendulum-embed-v1"
    >>> task.id, task.obs_dim, task.dt
    ('pendulum-embed-v1', 3, 0.05)

A task fixes the system, the observation map, the sample interval dt, the ranges initial states
are drawn from (uniform), the constant controls, and the trajectory lengths. Its version is part
of every dataset's name: a change that alters generated data bumps it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from symoden_bench import systems

PI = math.pi
_PAIRS = ((0.0, 0.0), (0.0, 1.0), (0.0, -1.0), (0.0, 2.0), (0.0, -2.0),
          (1.0, 0.0), (-1.0, 0.0), (2.0, 0.0), (-2.0, 0.0))
_SCALARS = ((-2.0,), (-1.0,), (0.0,), (1.0,), (2.0,))


@dataclass(frozen=True)
class Condition:
    """A change to a task's data, named in its variant's id (``cartpole+noise1pct-v1``).

    ``noise``: Gaussian noise on the training observations only, its standard deviation this
    fraction of each coordinate's standard deviation over the training data (q, v; q, p for
    (q, p) data; angles wrapped to (-pi, pi] and perturbed as angles, then embedded again, so
    that every (cos, sin) pair stays on the circle). ``decay``: linear joint damping on every
    joint, D = decay * diag(M(q = 0)), 1/s: alone, it slows a free joint's velocity at this rate
    (the system itself changes, so every split, test and prediction too, is of the damped
    system). ``version`` is the variant's: a change that alters its data bumps it."""

    name: str
    noise: float = 0.0
    decay: float = 0.0
    version: int = 1
    description: str = ""


CONDITIONS = {c.name: c for c in (
    Condition("noise1pct", noise=0.01, description="training observations with Gaussian noise "
              "of 1% of each coordinate's standard deviation"),
    Condition("noise5pct", noise=0.05, description="training observations with Gaussian noise "
              "of 5% of each coordinate's standard deviation"),
    Condition("friction-low", decay=0.1, description="joint damping D = 0.1/s diag(M(0)) on "
              "every joint"),
    Condition("friction-high", decay=0.5, description="joint damping D = 0.5/s diag(M(0)) on "
              "every joint"),
)}
"""The conditions by name; ``tasks.get("cartpole+noise1pct")`` is task 3 under the first."""


@dataclass(frozen=True)
class Task:
    """A learning task: system, observation, dt, initial-state ranges, controls, lengths.

    ``q_range`` holds (low, high) per coordinate; ``rate_range`` (low, high) per coordinate of the
    second half of the state: velocities v (rad/s, m/s), or momenta p where ``observation`` is
    ``"qp"`` (task 1). ``controls`` lists the constant inputs, each of length nu. ``annulus``
    (r_min, r_max): initial (q, p) uniform in radius and angle in that annulus of the phase plane
    instead (HNN's sampling; one coordinate, (q, p) observed). ``ablation``: a variant for one of
    the paper's ablations, not one of the six benchmark tasks.
    """

    name: str
    paper_task: int
    system: str
    observation: str
    dt: float
    q_range: tuple[tuple[float, float], ...]
    rate_range: tuple[tuple[float, float], ...]
    controls: tuple[tuple[float, ...], ...]
    points: int = 20
    prediction_points: int = 40
    n_test: int = 64
    version: int = 1
    description: str = ""
    annulus: tuple[float, float] | None = None
    ablation: bool = False
    condition: Condition | None = None

    @property
    def id(self) -> str:
        """Versioned name, e.g. ``pendulum-embed-v1``: what every published number cites."""
        return f"{self.name}-v{self.version}"

    @property
    def sys(self) -> systems.System:
        """The system (damped where the task's condition says so)."""
        return systems.load(self.system, self.damping)

    @functools.cached_property
    def damping(self) -> tuple[float, ...] | None:
        """The condition's joint damping (nq,), or None: D = decay * diag(M(q = 0))."""
        if self.condition is None or not self.condition.decay:
            return None
        base = systems.load(self.system)
        M0 = base.mass_matrix(np.zeros((1, base.nq)))[0]
        return tuple(float(self.condition.decay * M0[i, i]) for i in range(base.nq))

    @property
    def base(self) -> "Task":
        """The task without its condition."""
        return get(self.name.split("+")[0])

    @property
    def nq(self) -> int:
        return len(self.q_range)

    @property
    def nu(self) -> int:
        return len(self.controls[0])

    @property
    def zero_control(self) -> int:
        """The index of u = 0 in ``controls`` (its group of trajectories is the unforced one)."""
        return next(i for i, u in enumerate(self.controls) if not any(u))

    @property
    def obs_names(self) -> tuple[str, ...]:
        return self.sys.observation_names(self.observation)

    @property
    def obs_dim(self) -> int:
        return len(self.obs_names)

    def observe(self, q, v):
        """Observations x (..., obs_dim) of states q, v (..., nq); numpy or torch."""
        return self.sys.observe(q, v, self.observation)

    def unobserve(self, x):
        """States (q, v) of observations x (..., obs_dim); angles from atan2(sin, cos)."""
        shape = tuple(getattr(x, "shape", np.shape(x)))
        if not shape or shape[-1] != self.obs_dim:
            raise ValueError(f"{self.name}: x must have shape (..., {self.obs_dim}) "
                             f"({', '.join(self.obs_names)}), got {shape}")
        return self.sys.unobserve(x, self.observation)

    def energy(self, x):
        """Analytic total energy (J) of observations x (..., obs_dim), shape (...)."""
        return self.sys.energy(*self.unobserve(x))

    def sample_initial(self, rng: np.random.Generator, n: int):
        """n initial states (q0, v0), each (n, nq), uniform in the task's ranges. Row k depends only
        on the stream's first k draws, so a smaller draw is a prefix of a larger one."""
        if self.annulus is not None:        # HNN's: radius and angle uniform, (q, p) = r (cos, sin)
            r_lo, r_hi = self.annulus
            u = rng.random((n, 2))
            r, theta = r_lo + (r_hi - r_lo) * u[:, :1], 2 * np.pi * u[:, 1:]
            q0, second = r * np.cos(theta), r * np.sin(theta)
        else:
            lo, hi = np.array(self.q_range + self.rate_range, dtype=np.float64).T
            z = lo + (hi - lo) * rng.random((n, 2 * self.nq))
            q0, second = z[:, :self.nq], z[:, self.nq:]
        v0 = self.sys.velocity(q0, second) if self.observation == "qp" else second
        return q0, v0

    def spec(self) -> dict:
        """Everything that defines the task, as plain JSON-able data (a clean task's as before
        conditions existed, so that its datasets' keys are unchanged)."""
        d = asdict(self)
        if self.condition is None:
            del d["condition"]
        return d


_BOX_ACROBOT = ((-PI, PI), (-PI, PI))
_TASKS = (
    Task("pendulum-qp", 1, "pendulum", "qp", 0.05, ((-PI, 2 * PI),), ((-PI, 2 * PI),), _SCALARS,
         description="pendulum, (q, p) observed, learning on R^1"),
    Task("pendulum-embed", 2, "pendulum", "embed", 0.05, ((-PI, PI),), ((-1.0, 1.0),), _SCALARS,
         description="pendulum, (cos q, sin q, qdot) observed, learning on S^1"),
    Task("cartpole", 3, "cartpole", "embed", 0.02, ((-0.5, 0.5), (-PI, PI)),
         ((-0.05, 0.05), (-3.0, 3.0)), _SCALARS,
         description="cartpole, force on the cart, learning on R^1 x S^1"),
    Task("acrobot", 4, "acrobot", "embed", 0.05, _BOX_ACROBOT, _BOX_ACROBOT, _SCALARS,
         description="acrobot, torque on the elbow, learning on T^2"),
    Task("cartpole-fa", 5, "cartpole-fa", "embed", 0.02, ((-0.5, 0.5), (-PI, PI)),
         ((-0.05, 0.05), (-3.0, 3.0)), _PAIRS,
         description="fully-actuated cartpole (cart force, hinge torque), on R^1 x S^1"),
    Task("acrobot-fa", 6, "acrobot-fa", "embed", 0.05, _BOX_ACROBOT, _BOX_ACROBOT, _PAIRS,
         description="fully-actuated acrobot (elbow, shoulder torques), on T^2"),
    # Appendix C (the descriptions say "D": they are part of the datasets' cache keys), HNN
    # against unstructured SymODEN: unforced pendulum, (q, p) observed, 45 points
    # per training trajectory, predictions over 90; initial states in HNN's annulus (radius 1.3 to
    # 2.3, as Greydanus et al.'s pendulum: no trajectory passes the inverted position) or in
    # task 1's rectangle
    Task("pendulum-qp-annulus", 1, "pendulum", "qp", 0.05, ((-2.3, 2.3),), ((-2.3, 2.3),),
         ((0.0,),), points=45, prediction_points=90, annulus=(1.3, 2.3), ablation=True,
         description="appendix D: unforced pendulum, (q, p) in HNN's annulus"),
    Task("pendulum-qp-rectangle", 1, "pendulum", "qp", 0.05, ((-PI, 2 * PI),), ((-PI, 2 * PI),),
         ((0.0,),), points=45, prediction_points=90, ablation=True,
         description="appendix D: unforced pendulum, (q, p) in task 1's rectangle"),
)
_REGISTRY = {t.name: t for t in _TASKS}


def names(ablations: bool = False) -> tuple[str, ...]:
    """The six benchmark tasks' names (with ``ablations``, also the variants of the paper's
    ablations); `get` accepts each, also with its version suffix (e.g. ``-v1``)."""
    return tuple(t.name for t in _TASKS if ablations or not t.ablation)


def conditions() -> tuple[str, ...]:
    """The names of the conditions (`CONDITIONS`) a task's name may carry after a ``+``."""
    return tuple(CONDITIONS)


@functools.lru_cache(maxsize=None)
def variant(task: str | Task, condition: str) -> Task:
    """``task`` under ``condition`` (a name of `CONDITIONS`): ``TASK+CONDITION``."""
    base = get(task)
    if base.condition is not None:
        raise KeyError(f"task {base.name!r} already has a condition")
    if condition not in CONDITIONS:
        raise KeyError(f"unknown condition {condition!r}; known conditions: "
                       f"{', '.join(CONDITIONS)}")
    c = CONDITIONS[condition]
    if c.noise and base.annulus is not None:
        raise KeyError(f"condition {condition!r} is for the benchmark's tasks, not {base.name}")
    return replace(base, name=f"{base.name}+{c.name}", version=c.version, condition=c,
                   description=f"{base.description}; {c.description}")


def get(name: str | Task) -> Task:
    """The task called ``name``, or its versioned id (``pendulum-embed-v1``), optionally under a
    condition (``cartpole+noise1pct``, ``cartpole+noise1pct-v1``); a `Task` is returned as it
    is."""
    if isinstance(name, Task):
        return name
    if not isinstance(name, str):
        raise KeyError(f"a task is a name such as 'cartpole', got {name!r}")
    if "+" in name:
        stem, _, version = name.rpartition("-v")
        if not stem or not version.isdigit():
            stem, version = name, None
        base, _, condition = stem.partition("+")
        task = variant(base, condition)
        if version is not None and version != str(task.version):
            raise KeyError(f"unknown task {name!r}: {task.name} is {task.id}")
        return task
    task = _REGISTRY.get(name)
    if task is None:
        base, _, version = name.rpartition("-v")
        task = _REGISTRY.get(base)
        if task is None or version != str(task.version):
            known = ", ".join(f"{t.name} ({t.id})" for t in _TASKS)
            raise KeyError(f"unknown task {name!r}; known tasks: {known}")
    return task


__all__ = ["Task", "Condition", "CONDITIONS", "get", "names", "conditions", "variant"]
