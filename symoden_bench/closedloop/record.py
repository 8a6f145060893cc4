"""One scenario run from its exact start (`run_scenario`), and its record (`record`): the summary
a run folder keeps, the figure of its states and controls, and its video.

    >>> from symoden_bench.closedloop import record
    >>> ep = record.run_scenario("pendulum-swingup", model=None)       # the true model's law
    >>> record.record(ep, "pendulum-swingup", plot="swingup.png", video="swingup.mp4")
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from symoden_bench.closedloop.episode import Episodes, run_episodes
from symoden_bench.closedloop.scenarios import get as _get


def run_scenario(name: str, model=None, controller: str | None = None, **law) -> Episodes:
    """One episode of scenario ``name`` from its start without perturbation, under
    ``controller`` (default: the scenario's) built from the true model, or from ``model`` (a
    trained family of the scenario's task); ``law`` replaces gains of the scenario's law
    (energy shaping: K_d on p, a, K_p, q_target). ModelLacks, TaskMismatch (one line) before
    any step for a model that cannot drive it."""
    from symoden_bench.closedloop import cells

    s = _get(name)
    if law:
        unknown = sorted(set(law) - {"K_d", "a", "K_p", "q_target"})
        if unknown:
            raise ValueError(f"unknown gain(s) {', '.join(unknown)}; energy shaping takes K_d, "
                             f"a, K_p, q_target")
        from dataclasses import replace
        s = replace(s, law={**s.law, **law})
    cm = cells.control_model(s, "truth" if model is None else "learned", model)
    ctrl = cells.controller(s, controller or s.controller, cm)
    ep = run_episodes(ctrl, s.domain, s.env_task, seeds=(0,), **{**s.options, "init_noise": 0.0})
    ep.info.update(scenario=name, controller=controller or s.controller, law=dict(s.law))
    return ep


def summary(ep: Episodes) -> dict:
    """The summary of a one-episode run: ``success`` (held), ``reached``, ``held``,
    time_to_target_s (None where not reached), ``return``, peak_abs_u, effort,
    clipped_fraction, ``failure`` (or None) and the controller with its law's gains."""
    from symoden_bench.closedloop.cells import jsonable
    ttt = float(ep.time_to_target_s[0])
    law = jsonable(ep.info.get("law", {}))
    return {"success": bool(ep.held[0]), "reached": bool(ep.reached[0]),
            "held": bool(ep.held[0]), "time_to_target_s": None if np.isnan(ttt) else ttt,
            "return": float(ep.returns[0]), "peak_abs_u": float(ep.peak_abs_u[0]),
            "effort": float(ep.effort[0]), "clipped_fraction": float(ep.clipped_fraction[0]),
            "failure": ep.failure[0] or None, "controller": ep.info.get("controller"),
            "law": law, "rule": ep.info.get("rule")}


def law_text(summary: dict) -> str:
    """'K_d = 9 on p' of a summary (older summaries: 'K_d = 3 on dq/dt'); '' without one."""
    law = summary.get("law") or ({"K_d": summary["K_d"]} if "K_d" in summary else {})
    if "K_d" not in law:
        return ""
    on = "dq/dt" if summary.get("damping_on") == "v" else "p"
    return f"K_d = {law['K_d']:g} on {on}"


@dataclass
class Trajectory:
    """Episode 0 up to where it stopped, as `plots.control_figure` draws it: t (T + 1,) s, q, v
    (T + 1, nq), u (T, nu) and the target q_target (nq,)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    q_target: np.ndarray


def trajectory(ep: Episodes, name: str) -> Trajectory:
    """Episode 0 of scenario ``name`` up to where it stopped."""
    from symoden_bench import tasks
    from symoden_bench.closedloop.model import ControlModel
    s = _get(name)
    T = int(ep.steps[0])
    q, v = tasks.get(s.model_task).unobserve(ep.x[0, :T + 1])
    return Trajectory(t=ep.dt * np.arange(T + 1), q=np.asarray(q), v=np.asarray(v),
                      u=ep.u[0, :T], q_target=ControlModel.truth(s.domain).q_up.copy())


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


def record(ep: Episodes, name: str, *, run_dir=None, plot=None, video=None, model=None,
           title: str = "", render_errors: str = "raise", result: str | None = None) -> dict:
    """Write episode 0 of scenario ``name`` (`run_scenario`'s), the one way every caller records
    control: a figure of its states and controls (``plot``, .png), a video with the time and u
    overlaid up to where it stopped (``video``, .mp4 or .gif; with ``model``, its open-loop
    prediction as a translucent ghost) and, with ``run_dir`` (a run's folder), the `summary`
    as that run's control result (`store.control_json`), written last. ``plot`` and ``video``:
    a path, True (the run folder's own names) or None. ``render_errors="record"``: a video that
    cannot be rendered (no GL) is noted as ``video_error`` instead of raising. ``result``: the
    name the run folder keeps it under (default ``name``; a run with gains set by hand keeps its
    own, beside the scenario's). Returns the summary (with ``path`` where written)."""
    from symoden_bench import store, tasks
    from symoden_bench._gl import RenderError
    from symoden_bench._io import write_json

    s = _get(name)
    result = result or name
    out = summary(ep)
    if plot is True or video is True:
        if run_dir is None:
            raise ValueError("plot=True or video=True writes into a run's folder: give run_dir")
        plot = store.control_plot(run_dir, result) if plot is True else plot
        video = store.control_video(run_dir, result) if video is True else video
    task = tasks.get(s.model_task)
    path = trajectory(ep, name)
    if plot is not None:
        from symoden_bench import plots
        plots.control_figure(path, task.sys.coordinates, task.sys.controls, plot, title,
                             angular=task.sys.angular)
    if video is not None:
        try:
            _write_video(path, task, video, model)
        except RenderError as e:
            if render_errors != "record":
                raise
            out["video_error"] = str(e)
    if run_dir is not None:
        where = store.control_json(run_dir, result)
        write_json(where, out)
        out["path"] = str(where)
    return out


def record_error(run_dir, name: str, error: BaseException) -> None:
    """Record a scenario of a run that could not start (a model that cannot drive it) as the
    run's control result: ``{"success": false, "error": ...}``."""
    from symoden_bench import store
    from symoden_bench._io import write_json
    write_json(store.control_json(run_dir, name),
               {"success": False, "error": f"{type(error).__name__}: {error}"})


def _write_video(path: Trajectory, task, where, model=None) -> None:
    from symoden_bench import render
    from symoden_bench.metrics import predicted_q
    ghost = None
    if model is not None:
        ghost = hold_last_finite(
            predicted_q(model, task, path.q[0], path.v[0], path.u, len(path.u)), path.q[0])
    frames = render.frames(task.sys, path.q, ghost_q=ghost,
                           labels=render.time_labels(path.t, path.u))
    render.write_video(where, frames, fps=1 / task.dt)
