"""What every symoden-bench environment shares: the physics of a benchmark MJCF file, and a
`dm_control.suite.base.Task` that brings the system upright and holds it there.

A domain module (`pendulum`, `cartpole`, `acrobot`) subclasses `UprightTask` with its system,
its start, its default limits and its tilts (link angles from upright); `environment` builds the
`dm_control.rl.control.Environment` from such a class and the user's options.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from numbers import Real
from pathlib import Path
from typing import ClassVar

import mujoco as mujoco_raw
import numpy as np
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import rewards
from dm_env import specs

from symoden_bench import systems, tasks
from symoden_bench.envs import success

ANGLE_TOL = 0.05
"""rad: a link within this of upright earns its full uprightness (the reward's; the success rule is envs.success's)."""
OFFSET_TOL = 0.05
"""m: a cart within this of the rail's centre earns its full centring."""
REST_TOL = 0.05
"""rad/s and m/s: a state whose velocity norm is within this earns its full stillness (the reward's)."""
SPEED_MARGIN = 5.0
"""rad/s and m/s: past REST_TOL by this, the stillness factor falls to its floor's 0.1 share."""
INIT_NOISE = 0.05
"""Default half-width of the uniform perturbation of the start: rad or m on q, per s on v."""
UNBOUNDED = float(np.finfo(np.float32).max)
"""The observation bound of a coordinate nothing bounds (velocities): float32's largest finite
number, as gymnasium's CartPole declares its velocities. Finite, so gymnasium's check_env does
not warn of an infinite bound, and far beyond any state MuJoCo integrates (it resets a state with
|v| > 1e10); nothing is clipped to it."""
PLANT_LENGTHS = ("body_pos", "body_ipos", "geom_pos", "geom_size", "site_pos", "site_size",
                 "jnt_pos", "cam_pos")
"""The model's length fields that `Physics.scale_plant` scales."""
REWARD_MATERIALS = ("link", "link2", "cart")
"""The MJCF materials (mjcf/scene.xml) that `visualize_reward` colours by the reward."""
REWARD_RGBA = np.array([0.25, 0.85, 0.35, 1.0])
"""The colour of those materials at reward 1 (their own at reward 0)."""


def wrap(a):
    """Angles into (-pi, pi], rad."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)


class Physics(mujoco.Physics):
    """The dm_control physics of one benchmark MJCF file (``mjcf/<system>.xml``, as is)."""

    @classmethod
    def of_system(cls, name: str) -> "Physics":
        """The physics of system ``name``, from the file `systems.mjcf_dir` finds."""
        path = systems.mjcf_dir() / f"{name}.xml"
        if not path.is_file():
            raise systems.ModelFileError(f"MJCF file of system {name!r} not found: {path}")
        physics = cls.from_xml_path(str(path))
        physics.xml_path = path
        return physics

    def state_qv(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of (q, v): generalised coordinates (nq,), rad or m, and velocities (nq,)."""
        return self.data.qpos.copy(), self.data.qvel.copy()

    def scale_plant(self, s: float) -> None:
        """Scale every mass and every length of the model by ``s``, in place: masses by s,
        positions and sizes by s, rotational inertias by s^3 (they go as m L^2); gravity, the
        actuators' gears, joint ranges and the task's limits stay. A shifted plant for control
        under model error, from the same MJCF file."""
        m = self.model
        m.body_mass[:] *= s                 # mj_setConst below recomputes the subtree masses
        m.body_inertia[:] *= s ** 3
        for name in PLANT_LENGTHS:
            getattr(m, name)[:] *= s
        mujoco_raw.mj_setConst(m.ptr, self.data.ptr)
        self.forward()

    def push(self, impulse: float) -> None:
        """Apply a horizontal impulse (N s, along world x) at the centre of mass of the last body
        (the pole, or the acrobot's distal link): v += M(q)^-1 J_c(q)^T (impulse, 0, 0)."""
        m, d = self.model.ptr, self.data.ptr
        self.forward()
        jac = np.zeros((3, m.nv))
        mujoco_raw.mj_jacBodyCom(m, d, jac, None, m.nbody - 1)
        M = np.zeros((m.nv, m.nv))
        mujoco_raw.mj_fullM(m, d, M)
        self.data.qvel[:] += np.linalg.solve(M, jac[0] * impulse)
        self.forward()


def _positive_finite(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not (
            math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _vector(name: str, value, n: int) -> np.ndarray:
    try:
        arr = None if isinstance(value, (str, bytes)) else np.asarray(
            value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {n} finite number(s), got {value!r}")
    return arr


class UprightTask(base.Task):
    """Bring the system upright and hold it at rest, from a start perturbed by the task's
    `random`; the benchmark task `benchmark_task` (symoden_bench.tasks) gives the observation
    and the control interval dt.

    Observation: ``position`` (the task's embedded positions, e.g. (x, cos phi, sin phi)) then
    ``velocity`` (v = dq/dt, (nq,)); concatenated, exactly ``benchmark_task.observe(q, v)``.
    Action: u (nu,), N or N m, limited to |u_i| <= u_max_i (beyond it, clipped). Reward in [0, 1]:
    the product of uprightness (1 within ANGLE_TOL of upright per link, 0 hanging), centring
    (translational coordinates: 1 within OFFSET_TOL, 0.55 at the margin, 1/2 far), stillness (1 at
    rest, 0.55 at REST_TOL + SPEED_MARGIN, 1/2 fast) and small control (1 at u = 0, 4/5 at
    |u| = u_max), each built on `dm_control.utils.rewards.tolerance`: 1 upright at rest, 0 hanging.

    Options: u_max (a number or one per actuator, > 0), init_noise (>= 0), q0 and v0 (nq,) the
    unperturbed start (default q_start, at rest), random (None, an int seed or a RandomState);
    for control under model error, plant_scale (> 0: every mass and length of the true plant
    scaled by it, `Physics.scale_plant`; the observation and the reward stay the task's) and push
    (N s: a horizontal impulse on the last body at the episode's midpoint, `Physics.push`).

    Success (`symoden_bench.envs.success`, the closed loop's rule): after every step, `reached`
    and `held` say whether the episode so far has been upright and still for HOLD_S at some time,
    and over its last HOLD_S; both turn False for good once a rule of the task is broken.
    ``visualize_reward`` (dm_control's flag) colours the moving parts from their own colour
    (reward 0) to REWARD_RGBA (reward 1), blended by reward^4 as dm_control's suite does.
    """

    system: ClassVar[str]
    """The symoden_bench.systems name, also the MJCF file's stem."""
    benchmark_task: ClassVar[str]
    """The symoden_bench.tasks name whose observation and dt the environment uses."""
    q_start: ClassVar[tuple[float, ...]]
    """The unperturbed start, rad or m."""
    u_max_default: ClassVar[tuple[float, ...]]
    """Default actuator limits, one per actuator in MJCF order, N or N m."""
    time_limit_default: ClassVar[float]
    """Default episode length, s."""
    offset_margin: float = 2.4
    """m: a translational offset this far past OFFSET_TOL drops its centring factor to 0.55."""
    position_bound: float = UNBOUNDED
    """m: the observation bound of a translational coordinate (none but the cart's has one)."""

    def __init__(self, *, u_max=None, init_noise: float = INIT_NOISE, q0=None, v0=None,
                 random=None, plant_scale: float = 1.0, push: float = 0.0):
        if not (random is None or isinstance(random, np.random.RandomState) or (
                isinstance(random, (int, np.integer)) and not isinstance(random, bool)
                and random >= 0)):
            raise ValueError(f"random must be None, an int seed >= 0 or a np.random.RandomState, "
                             f"got {random!r}")
        super().__init__(random=random)
        self.time_limit: float | None = None        # set by `environment`
        self.n_steps: int | None = None
        self.sys = systems.load(self.system)
        self.learning_task = tasks.get(self.benchmark_task)
        nq, nu = self.sys.nq, self.sys.nu
        u_max = self.u_max_default if u_max is None else u_max
        if isinstance(u_max, np.ndarray):
            u_max = u_max.tolist()
        if isinstance(u_max, Real) and not isinstance(u_max, bool):
            u_max = (u_max,) * nu
        if isinstance(u_max, (str, bytes)) or not hasattr(u_max, "__len__") or len(u_max) != nu:
            raise ValueError(f"u_max must be a number > 0 or {nu} of them (one per actuator "
                             f"{self.sys.controls}), got {u_max!r}")
        self.u_max = np.array([_positive_finite("u_max", x) for x in u_max])
        if isinstance(init_noise, bool) or not isinstance(init_noise, Real) or not (
                math.isfinite(init_noise) and init_noise >= 0):
            raise ValueError(f"init_noise must be a finite number >= 0, got {init_noise!r}")
        self.init_noise = float(init_noise)
        self.q0 = _vector("q0", self.q_start if q0 is None else q0, nq)
        self.v0 = _vector("v0", np.zeros(nq) if v0 is None else v0, nq)
        self.plant_scale = _positive_finite("plant_scale", plant_scale)
        if isinstance(push, bool) or not isinstance(push, Real) or not math.isfinite(push):
            raise ValueError(f"push must be a finite number (N s), got {push!r}")
        self.push = float(push)
        self._clock: success.Clock | None = None
        self._broken = False
        self._steps = 0

    # --- the suite's Task interface ------------------------------------------------------------
    def initialize_episode(self, physics: Physics) -> None:
        """q = q0 + U(-s, s), v = v0 + U(-s, s) per coordinate, s = init_noise, from `random`."""
        nq, s = self.sys.nq, self.init_noise
        physics.data.qpos[:] = self.q0 + self.random.uniform(-s, s, nq)
        physics.data.qvel[:] = self.v0 + self.random.uniform(-s, s, nq)
        physics.data.ctrl[:] = 0.0
        super().initialize_episode(physics)     # dm_control's: after_step, colours the start
        self._clock = success.Clock(1, self.learning_task.dt)   # the start is not a sample
        self._broken = False
        self._steps = 0

    def action_spec(self, physics: Physics) -> specs.BoundedArray:
        """u (nu,) float64 within +-u_max."""
        return specs.BoundedArray((self.sys.nu,), np.float64, -self.u_max, self.u_max,
                                  name="\t".join(self.sys.controls))

    def before_step(self, action, physics: Physics) -> None:
        """Set the actuators to ``action`` clipped to +-u_max; a non-finite or misshapen action is
        refused (ValueError) before it reaches MuJoCo."""
        u = np.asarray(getattr(action, "continuous_actions", action), dtype=np.float64)
        if u.shape != (self.sys.nu,) and u.size == self.sys.nu:
            u = u.reshape(self.sys.nu)
        if u.shape != (self.sys.nu,):
            raise ValueError(f"action must have shape ({self.sys.nu},), got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action has a non-finite entry: {u}")
        physics.set_control(np.clip(u, -self.u_max, self.u_max))
        if self.push and self.n_steps is not None and self._steps == self.n_steps // 2:
            physics.push(self.push)                      # at the episode's midpoint
        self._steps += 1

    def after_step(self, physics: Physics) -> None:
        """Count the new state for the success rule; colour by the reward if asked
        (`visualize_reward`). Nothing here touches the state."""
        q, v = physics.state_qv()
        self._broken = self._broken or self.out_of_range(q)
        if self._clock is not None:
            self._clock.tick(np.atleast_1d(success.upright_and_still(self.tilts(q), v)))
        if self.visualize_reward:
            blend = self.get_reward(physics) ** 4
            rgba = physics.named.model.mat_rgba
            for name in REWARD_MATERIALS:
                own = self.sys.model.material(name).rgba
                rgba[name] = blend * REWARD_RGBA + (1.0 - blend) * own

    def get_observation(self, physics: Physics) -> OrderedDict:
        """``position`` (obs_dim - nq,) and ``velocity`` (nq,): the benchmark task's observation."""
        q, v = physics.state_qv()
        x = np.asarray(self.learning_task.observe(q, v), dtype=np.float64)
        nq = self.sys.nq
        return OrderedDict(position=x[:-nq], velocity=x[-nq:])

    def get_reward(self, physics: Physics) -> float:
        q, v = physics.state_qv()
        return self.reward(q, v, physics.control())

    def get_termination(self, physics: Physics):
        """None while the episode goes on; 0.0 (terminal) when a rule of the task is broken."""
        q, _ = physics.state_qv()
        return 0.0 if self.out_of_range(q) else None

    # --- the domain's geometry (subclasses) -------------------------------------------------------
    def tilts(self, q: np.ndarray) -> np.ndarray:
        """Each link's angle from upright in the world, (n_links,), rad in (-pi, pi]."""
        raise NotImplementedError

    def offsets(self, q: np.ndarray) -> np.ndarray:
        """Translational coordinates' offsets from their targets, (n,), m (none by default)."""
        return np.zeros(0)

    def out_of_range(self, q: np.ndarray) -> bool:
        """Whether q breaks a rule of the task that ends the episode (none by default)."""
        return False

    # --- reward -----------------------------------------------------------------------------------
    def reward(self, q: np.ndarray, v: np.ndarray, u: np.ndarray) -> float:
        """The reward (in [0, 1]) of state q, v (nq,) under control u (nu,)."""
        tilt = np.abs(self.tilts(q))
        upright = np.prod(rewards.tolerance(tilt, bounds=(0.0, ANGLE_TOL),
                                            margin=np.pi - ANGLE_TOL, sigmoid="cosine",
                                            value_at_margin=0.0))
        offset = self.offsets(q)
        centred = 1.0
        if offset.size:
            c = rewards.tolerance(offset, bounds=(-OFFSET_TOL, OFFSET_TOL),
                                  margin=self.offset_margin)
            centred = float(np.prod((1.0 + c) / 2.0))
        speed = float(np.linalg.norm(v))
        still = (1.0 + rewards.tolerance(speed, bounds=(0.0, REST_TOL), margin=SPEED_MARGIN)) / 2
        effort = rewards.tolerance(np.asarray(u, dtype=np.float64) / self.u_max, margin=1.0,
                                   value_at_margin=0.0, sigmoid="quadratic")
        small_control = (4.0 + float(np.mean(effort))) / 5.0
        return float(upright * centred * still * small_control)

    # --- for users ----------------------------------------------------------------------------
    @property
    def xml_path(self) -> Path:
        return self.sys.xml_path

    @property
    def reached(self) -> bool:
        """Whether this episode, so far, was upright and still for HOLD_S without a break at some
        time (`envs.success`) and broke no rule of the task; False before the first step."""
        return self._clock is not None and bool(self._clock.reached[0]) and not self._broken

    @property
    def held(self) -> bool:
        """Whether this episode was upright and still over its last HOLD_S (`envs.success`) and
        broke no rule of the task: the verdict of success at its end."""
        return self._clock is not None and bool(self._clock.held[0]) and not self._broken

    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), (obs_dim,) each, of the flat observation x: +-position_bound on a
        translational coordinate, +-1 on cos and sin, +-UNBOUNDED on velocities."""
        nr, m, nq = len(self.sys.translational), len(self.sys.angles), self.sys.nq
        high = np.concatenate([np.full(nr, self.position_bound), np.ones(2 * m),
                               np.full(nq, UNBOUNDED)])
        assert high.shape == (self.learning_task.obs_dim,)
        return -high, high


def environment(task_cls: type[UprightTask], *, time_limit: float | None = None,
                flat_observation: bool = False, **task_options) -> control.Environment:
    """A `control.Environment` of ``task_cls`` with its options; control interval the benchmark
    task's dt, episodes of ``time_limit`` s (a whole number of dt; default the class's)."""
    task = task_cls(**task_options)
    dt = task.learning_task.dt
    time_limit = task_cls.time_limit_default if time_limit is None else time_limit
    time_limit = _positive_finite("time_limit", time_limit)
    n_steps = round(time_limit / dt)
    if n_steps < 1 or not math.isclose(n_steps * dt, time_limit, rel_tol=1e-9):
        raise ValueError(f"time_limit must be a whole number of control steps of dt = {dt} s, "
                         f"got {time_limit!r}")
    if not isinstance(flat_observation, bool):
        raise ValueError(f"flat_observation must be True or False, got {flat_observation!r}")
    physics = Physics.of_system(task.system)
    if task.plant_scale != 1.0:
        physics.scale_plant(task.plant_scale)
    task.time_limit, task.n_steps = time_limit, n_steps
    # dm_control ends an episode once step_count >= time_limit / control_timestep; n - 1/2 steps
    # ends it at exactly n steps whatever the rounding of n * dt / dt
    env = control.Environment(physics, task, time_limit=(n_steps - 0.5) * dt,
                              control_timestep=dt, flat_observation=flat_observation)
    return env
