"""Energy-shaping control (section 2.2 and appendix B of the paper) from a model that exposes V
and g, driving the true MJCF system in closed loop.

    u = g^T (g g^T)^-1 (dV/dq - dV_d/dq - K_d w),  w = dq/dt (or p),

potential shaping to V_d = a V + (q - q*)^T K_p (q - q*) / 2 (a = -1: V_d = -V, which puts the
minimum of the shaped energy at the upright position) plus damping injection. Only fully
actuated systems (g square and invertible) are handled: the law cannot shape an underactuated
system's energy at will.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import torch

from symoden_bench.models.base import Geometry


def wrap(a):
    """Angle differences into (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


@dataclass
class EnergyShaping:
    """The law above in q-space. ``V(q)``, ``g(q)`` (and ``M(q)`` when damping acts on p) take
    float64 tensors (B, nq). ``a``: coefficient of V in V_d; ``K_p`` (nq, nq) and ``q_target``: the
    quadratic part; ``angular``: per coordinate, whether q - q* is wrapped; ``damping_on``:
    ``"v"`` or ``"p"``."""

    V: callable
    g: callable
    K_d: float
    a: float = -1.0
    K_p: np.ndarray | None = None
    q_target: np.ndarray | None = None
    angular: tuple = ()
    damping_on: str = "v"
    M: callable | None = None

    def __call__(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u (B, nu) at states q, v (B, nq)."""
        qt = torch.tensor(np.asarray(q, dtype=np.float64), requires_grad=True)
        with torch.enable_grad():
            dV, = torch.autograd.grad(self.V(qt).sum(), qt)
        qt = qt.detach()
        dV = dV.numpy()
        force = (1 - self.a) * dV
        if self.K_p is not None:
            dq = np.asarray(q) - self.q_target
            dq = np.where(np.asarray(self.angular, dtype=bool), wrap(dq), dq)
            force = force - dq @ np.asarray(self.K_p).T
        w = np.asarray(v)
        if self.damping_on == "p":
            w = (self.M(qt).detach().numpy() @ w[..., None])[..., 0]
        force = force - self.K_d * w
        g = self.g(qt).detach().numpy()
        if g.shape[-1] != g.shape[-2]:
            raise ValueError("energy shaping needs a fully actuated system (g square)")
        return np.linalg.solve(g, force[..., None])[..., 0]      # g^T (g g^T)^-1 = g^-1 here


def _require_fully_actuated(system):
    if not system.fully_actuated:
        raise ValueError(f"energy shaping needs a fully actuated system; {system.name} has "
                         f"nu = {system.nu} actuator(s) for nq = {system.nq} coordinates "
                         f"(use its fully-actuated variant)")


def analytic_controller(system, **law) -> EnergyShaping:
    """The reference: the law built from the true V, g (and M) of ``system``."""
    _require_fully_actuated(system)
    return EnergyShaping(V=system.potential, g=system.input_matrix, M=system.mass_matrix,
                         angular=tuple(system.angular), **law)


def learned_controller(model, task, **law) -> EnergyShaping:
    """The law built from a trained model's V(y) and g(y) (and M = (M^-1)^-1), y the embedded
    positions of q. The model must expose V and g (SymODEN does)."""
    missing = {"V", "g"} - set(type(model).exposes)
    if missing:
        raise ValueError(f"model family {model.family!r} exposes no {' or '.join(sorted(missing))}: "
                         f"energy shaping needs a learned V and g (use a SymODEN run)")
    _require_fully_actuated(task.sys)
    G = Geometry.of(task)
    model = copy.deepcopy(model).double()        # float64 for the law; the caller's model stays

    def y_of(q):
        return task.observe(q, torch.zeros_like(q))[..., :G.dy]
    return EnergyShaping(V=lambda q: model.potential(y_of(q)),
                         g=lambda q: model.input_matrix(y_of(q)),
                         M=lambda q: torch.linalg.inv(model.M_inv_net(y_of(q))),
                         angular=tuple(task.sys.angular), **law)


MAX_CTRL = 1e10
"""MuJoCo's mjMAXVAL: a larger control is reset to zero by the simulator with only a warning."""


@dataclass
class ClosedLoop:
    """A controlled run: times t (N + 1,), states q, v (N + 1, nq), controls u (N, nu)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    q_target: np.ndarray
    summary: dict = field(default_factory=dict)


ENV_OF_SYSTEM = {"pendulum": ("pendulum", "swingup"), "cartpole": ("cartpole", "swingup"),
                 "acrobot": ("acrobot", "swingup"), "cartpole-fa": ("cartpole-fa", "upright"),
                 "acrobot-fa": ("acrobot-fa", "upright")}
"""The `symoden_bench.envs` environment (domain, task) that steps each system under control."""


def environment(system, q0, v0, steps: int, dt: float, u_limit: float | None = None):
    """The environment of ``system`` (`ENV_OF_SYSTEM`) started exactly at q0, v0 (no
    perturbation), ``steps`` control steps of ``dt`` (its task's), actuator limit ``u_limit``
    (None: MAX_CTRL, what MuJoCo accepts)."""
    from symoden_bench import envs
    if system.name not in ENV_OF_SYSTEM:
        raise ValueError(f"no environment steps system {system.name!r}; known: "
                         f"{', '.join(ENV_OF_SYSTEM)}")
    domain, task = ENV_OF_SYSTEM[system.name]
    env = envs.load(domain, task, q0=q0, v0=v0, init_noise=0.0, time_limit=steps * dt,
                    u_max=MAX_CTRL if u_limit is None else u_limit)
    if not np.isclose(env.control_timestep(), dt, rtol=1e-12):
        raise ValueError(f"dt = {dt} s is not the control step {env.control_timestep()} s of the "
                         f"{domain} {task} environment")
    return env


def run_closed_loop(system, controller, q0, v0, steps: int, dt: float, q_target,
                    u_limit: float | None = None, tol: float = 0.05, hold: float = 1.0) -> ClosedLoop:
    """Drive the system's environment (`environment`: `symoden_bench.envs`, the MJCF physics
    stepped at dt, zero-order hold) with ``controller`` (q, v (1, nq) -> u (1, nu)) read every
    dt, optional actuator limit |u| <= u_limit. Success: within ``tol`` (rad or m, and per s) of
    the target, angles wrapped, for the last ``hold`` seconds and at the end. A non-finite or
    diverging u, or a rule of the task broken (the cart's range), raises, naming the step."""
    if u_limit is not None and not (isinstance(u_limit, (int, float, np.number))
                                    and np.isfinite(u_limit) and u_limit > 0):
        raise ValueError(f"u_limit must be a finite number > 0, got {u_limit!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}")
    env = environment(system, q0, v0, steps, dt, u_limit)
    env.reset()
    q = np.empty((steps + 1, system.nq))
    v = np.empty((steps + 1, system.nq))
    u = np.empty((steps, system.nu))
    q[0], v[0] = env.physics.state_qv()
    for k in range(steps):
        uk = np.asarray(controller(q[k:k + 1], v[k:k + 1])[0], dtype=np.float64)
        if not np.all(np.isfinite(uk)):
            raise FloatingPointError(f"the controller gave a non-finite u = {uk} at step {k}")
        if np.abs(uk).max() > MAX_CTRL:
            # MuJoCo drops such a control with only a warning: the run would go on unforced
            raise FloatingPointError(f"the controller diverged at step {k} (t = {k * dt:g} s): "
                                     f"|u| = {np.abs(uk).max():.3g}, beyond the {MAX_CTRL:g} "
                                     f"MuJoCo accepts")
        u[k] = np.clip(uk, -env.task.u_max, env.task.u_max)       # what the environment applies
        ts = env.step(u[k])
        q[k + 1], v[k + 1] = env.physics.state_qv()
        if not (np.all(np.isfinite(q[k + 1])) and np.all(np.isfinite(v[k + 1]))):
            raise FloatingPointError(f"the closed loop diverged at step {k} (t = {k * dt:g} s): "
                                     f"the state became non-finite under |u| = "
                                     f"{np.abs(uk).max():.3g}")
        if ts.last() and k < steps - 1:
            raise RuntimeError(f"the episode ended at step {k} (t = {(k + 1) * dt:g} s): "
                               f"{system.name} left the task's range (|x| <= "
                               f"{getattr(env.task, 'cart_limit', float('nan')):g} m)")
    t = dt * np.arange(steps + 1)
    err = q - np.asarray(q_target)
    err = np.where(np.asarray(system.angular, dtype=bool), wrap(err), err)
    ok = (np.abs(err).max(1) < tol) & (np.abs(v).max(1) < tol)
    outside = np.nonzero(~ok)[0]
    reached = 0 if len(outside) == 0 else outside[-1] + 1
    held = int(round(hold / dt))
    summary = {"success": bool(reached <= steps - held),
               "time_to_target_s": float(t[reached]) if reached <= steps else None,
               "final_error": float(np.abs(err[-1]).max()), "final_speed": float(np.abs(v[-1]).max()),
               "peak_abs_u": float(np.abs(u).max()), "effort": float((u ** 2).sum() * dt),
               "tolerance": tol, "hold_s": hold}
    return ClosedLoop(t=t, q=q, v=v, u=u, q_target=np.asarray(q_target, dtype=float),
                      summary=summary)


@dataclass(frozen=True)
class Scenario:
    """A control scenario of the paper (docs/paper.md): the task whose model drives it, the law,
    the start, the target, and the tolerance (rad or m; per s) that counts as reached."""

    name: str
    task: str
    law: dict
    q0: tuple
    v0: tuple
    q_target: tuple
    steps: int
    tol: float = 0.05


# Damping on dq/dt, as the paper's footnote to its damping term has it for velocity data; p (the
# momentum M dq/dt) is the option (`damping_on="p"`). A model learned from velocities knows M^-1,
# V and g only up to its scale beta (M^-1 = beta M^-1_true, V = V_true / beta + c, g = g_true /
# beta), so its law's K_d on dq/dt acts as K_d * beta in true units (K_d on p would act as K_d
# whatever beta): each learned run's beta is in its metrics.json ("learned"). Gains, measured on
# the true model (success: within 0.05 of the target, held 1 s, by the end):
# - pendulum: the paper's K_d = 3 on dq/dt (= 9 on p, M = 1/3): 7.3 s to target, peak |u| 5.2;
# - cartpole: K_d = 2 on dq/dt: 4.4 s, peak 4.5 (1 on dq/dt: 6.3 s; 3: not settled in the 8 s);
# - acrobot: K_d = 8 on dq/dt: 9.1 s, peak |u| 8.2 N m (elbow) and 25.7 (shoulder), within the
#   environment's limits 10 and 40 (1, the public code's: +-0.29 rad at the end; 2: 0.07 rad;
#   3: 19.2 s; 4: 14.55 s but the elbow at 12.1; 6: 10.05 s, elbow 10.3; 10: 11.15 s; 12: 13.1 s).
#   On p, K_d = 2 settles from 8.25 s with peaks 6.0 and 18.1.
SCENARIOS = {
    "pendulum-swingup": Scenario("pendulum-swingup", "pendulum-embed",
                                 {"K_d": 3.0, "a": -1.0, "damping_on": "v"}, (0.0016,), (0.0,),
                                 (np.pi,), 200),
    "cartpole-fa-upright": Scenario(
        "cartpole-fa-upright", "cartpole-fa",
        {"K_d": 2.0, "a": -1.0, "K_p": np.diag([1.0, 0.0]), "q_target": np.zeros(2),
         "damping_on": "v"}, (1.0, 2.0), (0.0, 0.0), (0.0, 0.0), 400),
    "acrobot-fa-upright": Scenario("acrobot-fa-upright", "acrobot-fa",
                                   {"K_d": 8.0, "a": -1.0, "damping_on": "v"}, (0.05, 0.0),
                                   (0.0, 0.0), (np.pi, 0.0), 400),
}


SCENARIO_OF_TASK = {s.task: s.name for s in SCENARIOS.values()}
"""The scenario a task's model drives (pendulum-embed -> pendulum-swingup, ...)."""


def run_scenario(name: str, model=None, u_limit: float | None = None, K_d: float | None = None,
                 damping_on: str | None = None) -> ClosedLoop:
    """Scenario ``name`` under the analytic controller, or one built from ``model``; ``K_d`` and
    ``damping_on`` (``"p"`` or ``"v"``, i.e. dq/dt) replace the scenario's damping where given.
    The summary records the damping used (``K_d``, ``damping_on``)."""
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    from symoden_bench import tasks
    s = SCENARIOS[name]
    task = tasks.get(s.task)
    law = dict(s.law)
    if K_d is not None:
        if not (np.isfinite(K_d) and K_d >= 0):
            raise ValueError(f"K_d must be a finite number >= 0, not {K_d}")
        law["K_d"] = float(K_d)
    if damping_on is not None:
        if damping_on not in ("p", "v"):
            raise ValueError(f"damping acts on 'p' or 'v' (dq/dt), not {damping_on!r}")
        law["damping_on"] = damping_on
    c = (analytic_controller(task.sys, **law) if model is None
         else learned_controller(model, task, **law))
    result = run_closed_loop(task.sys, c, s.q0, s.v0, s.steps, task.dt, s.q_target,
                             u_limit=u_limit, tol=s.tol)
    result.summary.update(K_d=law["K_d"], damping_on=law.get("damping_on", "v"))
    return result


def damping_text(summary: dict) -> str:
    """'K_d = 2 on p' (or 'on dq/dt') of a closed-loop summary; '' for one written before the
    damping was recorded."""
    if "K_d" not in summary:
        return ""
    return f"K_d = {summary['K_d']:g} on {'p' if summary.get('damping_on') == 'p' else 'dq/dt'}"


def result_name(name: str, summary: dict) -> str:
    """The name a result of scenario ``name`` is stored under: the scenario's own under its own
    damping, else e.g. 'cartpole-fa-upright-damping-v-Kd2' (a result of its own, beside it)."""
    law = SCENARIOS[name].law
    if (summary["K_d"], summary["damping_on"]) == (law["K_d"], law.get("damping_on", "v")):
        return name
    return f"{name}-damping-{summary['damping_on']}-Kd{summary['K_d']:g}"


def hold_last_finite(q: np.ndarray, q0) -> np.ndarray:
    """Configurations q (T, nq) of a prediction that may blow up, held at the last finite row from
    the first non-finite one on (at q0 when none is finite): a ghost stops where its model did."""
    bad = ~np.isfinite(q).all(axis=1)
    if not bad.any():
        return q
    first = int(bad.argmax())
    q = q.copy()
    q[first:] = q[first - 1] if first else np.asarray(q0)
    return q


def record(result: ClosedLoop, name: str, *, run_dir=None, plot=None, video=None, model=None,
           title: str = "", render_errors: str = "raise") -> dict:
    """Write a closed loop of scenario ``name``, the one way every caller records control: a
    figure of its states and controls (``plot``, .png), a video with the time and u overlaid
    (``video``, .mp4 or .gif; with ``model``, its open-loop prediction as a translucent ghost)
    and, with ``run_dir`` (a run's folder), the summary as that run's control result
    (`store.control_json` under `result_name`), written last. ``plot`` and ``video``: a path,
    True (the run folder's own names, `store.control_plot` / `control_video`) or None.
    ``render_errors="record"``: a video that cannot be rendered (no GL) is noted in the summary
    as ``video_error`` instead of raising. Returns the summary (with ``path`` where written)."""
    from symoden_bench import store, tasks
    from symoden_bench._gl import RenderError
    from symoden_bench._io import write_json

    summary = dict(result.summary)
    rname = result_name(name, summary) if "K_d" in summary else name
    if plot is True or video is True:
        if run_dir is None:
            raise ValueError("plot=True or video=True writes into a run's folder: give run_dir")
        plot = store.control_plot(run_dir, rname) if plot is True else plot
        video = store.control_video(run_dir, rname) if video is True else video
    task = tasks.get(SCENARIOS[name].task)
    if plot is not None:
        from symoden_bench import plots
        plots.control_figure(result, task.sys.coordinates, task.sys.controls, plot, title,
                             angular=task.sys.angular)
    if video is not None:
        try:
            _write_video(result, task, video, model)
        except RenderError as e:
            if render_errors != "record":
                raise
            summary["video_error"] = str(e)
    if run_dir is not None:
        path = store.control_json(run_dir, rname)
        write_json(path, summary)
        summary["path"] = str(path)
    return summary


def record_error(run_dir, name: str, error: BaseException) -> None:
    """Record a controller of scenario ``name`` that could not run (diverged, singular) as the
    run's control result: ``{"success": false, "error": ...}``."""
    from symoden_bench import store
    from symoden_bench._io import write_json
    write_json(store.control_json(run_dir, name),
               {"success": False, "error": f"{type(error).__name__}: {error}"})


def _write_video(result: ClosedLoop, task, path, model=None) -> None:
    from symoden_bench import render
    from symoden_bench.metrics import predicted_q
    ghost = None
    if model is not None:
        ghost = hold_last_finite(
            predicted_q(model, task, result.q[0], result.v[0], result.u, len(result.u)),
            result.q[0])
    frames = render.frames(task.sys, result.q, ghost_q=ghost,
                           labels=render.time_labels(result.t, result.u))
    render.write_video(path, frames, fps=1 / task.dt)
