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

from symoden_bench.field import Geometry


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


def run_closed_loop(system, controller, q0, v0, steps: int, dt: float, q_target,
                    u_limit: float | None = None, tol: float = 0.05, hold: float = 1.0) -> ClosedLoop:
    """Simulate the MJCF system under ``controller`` read every dt (zero-order hold), optional
    actuator limit |u| <= u_limit. Success: within ``tol`` (rad or m, and per s) of the target,
    angles wrapped, for the last ``hold`` seconds and at the end."""
    if u_limit is not None and not (isinstance(u_limit, (int, float, np.number))
                                    and np.isfinite(u_limit) and u_limit > 0):
        raise ValueError(f"u_limit must be a finite number > 0, got {u_limit!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}")
    q = np.empty((steps + 1, system.nq))
    v = np.empty((steps + 1, system.nq))
    u = np.empty((steps, system.nu))
    q[0], v[0] = q0, v0
    for k in range(steps):
        uk = controller(q[k:k + 1], v[k:k + 1])[0]
        if not np.all(np.isfinite(uk)):
            raise FloatingPointError(f"the controller gave a non-finite u = {uk} at step {k}")
        if np.abs(uk).max() > MAX_CTRL:
            # MuJoCo drops such a control with only a warning: the run would go on unforced
            raise FloatingPointError(f"the controller diverged at step {k} (t = {k * dt:g} s): "
                                     f"|u| = {np.abs(uk).max():.3g}, beyond the {MAX_CTRL:g} "
                                     f"MuJoCo accepts")
        if u_limit is not None:
            uk = np.clip(uk, -u_limit, u_limit)
        u[k] = uk
        qs, vs = system.simulate(q[k:k + 1], v[k:k + 1], uk[None], 1, dt)
        q[k + 1], v[k + 1] = qs[0, 1], vs[0, 1]
        if not (np.all(np.isfinite(q[k + 1])) and np.all(np.isfinite(v[k + 1]))):
            raise FloatingPointError(f"the closed loop diverged at step {k} (t = {k * dt:g} s): "
                                     f"the state became non-finite under |u| = "
                                     f"{np.abs(uk).max():.3g}")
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
# - acrobot: K_d = 4 on dq/dt, the smallest integer gain that settles within the 20 s: 14.55 s,
#   peak 34.9 N m (1, the public code's: +-0.29 rad at the end; 2: 0.07 rad; 3: 19.2 s). On p,
#   K_d = 2 settles from 8.3 s with peak 18 N m: damping on p is kinder to the acrobot, whose M
#   at hanging is large.
SCENARIOS = {
    "pendulum-swingup": Scenario("pendulum-swingup", "pendulum-embed",
                                 {"K_d": 3.0, "a": -1.0, "damping_on": "v"}, (0.0016,), (0.0,),
                                 (np.pi,), 200),
    "cartpole-fa-upright": Scenario(
        "cartpole-fa-upright", "cartpole-fa",
        {"K_d": 2.0, "a": -1.0, "K_p": np.diag([1.0, 0.0]), "q_target": np.zeros(2),
         "damping_on": "v"}, (1.0, 2.0), (0.0, 0.0), (0.0, 0.0), 400),
    "acrobot-fa-upright": Scenario("acrobot-fa-upright", "acrobot-fa",
                                   {"K_d": 4.0, "a": -1.0, "damping_on": "v"}, (0.05, 0.0),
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


def record(result: ClosedLoop, name: str, *, plot=None, video=None, model=None,
           title: str = "") -> None:
    """Write a closed loop of scenario ``name`` as a figure of its states and controls (``plot``,
    .png) and a video (``video``, .mp4 or .gif) with the time and u overlaid; with ``model``, the
    model's open-loop prediction is drawn as a translucent ghost. Either path may be None."""
    from symoden_bench import tasks
    task = tasks.get(SCENARIOS[name].task)
    if plot is not None:
        from symoden_bench import plots
        plots.control_figure(result, task.sys.coordinates, task.sys.controls, plot, title,
                             angular=task.sys.angular)
    if video is not None:
        from symoden_bench import render
        from symoden_bench.metrics import predicted_q
        ghost = None
        if model is not None:
            ghost = hold_last_finite(
                predicted_q(model, task, result.q[0], result.v[0], result.u, len(result.u)),
                result.q[0])
        frames = render.frames(task.sys, result.q, ghost_q=ghost,
                               labels=render.time_labels(result.t, result.u))
        render.write_video(video, frames, fps=1 / task.dt)
