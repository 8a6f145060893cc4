"""How far the paper's looser ground truth is from ours, in the paper's own error metric.

The authors' public code made the pendulum's and the cartpole's data with scipy's RK45 at its
default tolerances (rtol 1e-3, atol 1e-6); ours is MuJoCo's RK4, exact to ~1e-14. This
integrates our datasets' initial states and controls that way, with our analytic equations of
motion, in the two ways such code calls `solve_ivp` (one call per sample interval, as a gym
environment steps; or one call per trajectory, sampled with t_eval), and scores the result
against our data exactly as a model is scored (squared error summed over a trajectory's points
and the observation's dimensions; mean and std over trajectories). That number is a floor under
the paper's errors that has nothing to do with a model: even the true dynamics, integrated as
the paper's data were, score it against exact data.

    python docs/results/paper/integrator_floor.py    # prints the Markdown table
"""

import numpy as np
from scipy.integrate import solve_ivp

from symoden_bench import data, tasks

TASKS = ("pendulum-qp", "pendulum-embed", "cartpole")


def rk45_trajectories(task, split, per_step: bool):
    """(B, T, obs) observations of the split's initial states and controls, integrated by RK45 at
    scipy's default tolerances: one call per dt (``per_step``) or one per trajectory."""
    sys = task.sys
    n, T = sys.nq, split.x.shape[1]

    def f(_, s, u):
        q, v = s[:n], s[n:]
        return np.concatenate([v, sys.acceleration(q[None], v[None], u[None])[0]])

    out = np.empty_like(split.x)
    for b in range(split.x.shape[0]):
        s = np.concatenate([split.q[b, 0], split.v[b, 0]])
        if per_step:
            states = [s]
            for _ in range(T - 1):
                s = solve_ivp(f, (0.0, task.dt), s, method="RK45", args=(split.u[b],)).y[:, -1]
                states.append(s)
            states = np.array(states)
        else:
            t = task.dt * np.arange(T)
            states = solve_ivp(f, (0.0, t[-1]), s, method="RK45", t_eval=t,
                               args=(split.u[b],)).y.T
        out[b] = task.observe(states[:, :n], states[:, n:])
    return out


def main() -> None:
    print("| task | split | per dt: mean | std | one call per trajectory: mean | std |")
    print("|---|---|---|---|---|---|")
    for name in TASKS:
        task = tasks.get(name)
        ds = data.load(name, 64, 0)
        for split_name, split in (("test", ds.test), ("prediction", ds.prediction)):
            cells = []
            for per_step in (True, False):
                err = ((rk45_trajectories(task, split, per_step) - split.x) ** 2).sum(axis=(1, 2))
                cells += [f"{err.mean():.3g}", f"{err.std():.3g}"]
            print(f"| {task.paper_task} `{name}` | {split_name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
