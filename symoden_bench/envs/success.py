"""The one success rule of every control scenario, on the state the environment reports.

A sample is *upright and still* when every link is within TILT_TOL of upright (the task's
`tilts`) and every velocity within SPEED_TOL. An episode has *reached* the target when its
samples after the start were upright and still for HOLD_S without a break at some time, and is
*held* when they are over its last HOLD_S. An episode that breaks a rule of its task (the cart's
range) or is given a non-finite u fails, whatever it reached before.
"""

from __future__ import annotations

import numpy as np

TILT_TOL = 0.1
"""rad: the largest link angle from upright that counts as upright."""
SPEED_TOL = 0.5
"""rad/s and m/s: the largest |v_i| that counts as still."""
HOLD_S = 1.0
"""s: how long the state must stay upright and still."""

RULE = (f"every link within {TILT_TOL} rad of upright and every |v_i| <= {SPEED_TOL} (rad/s, "
        f"m/s) for {HOLD_S:g} s without a break: 'reached' at some time, 'held' over the "
        f"episode's last {HOLD_S:g} s; an episode that breaks a rule of its task (the cart "
        f"within |x| <= 2.4 m) or is given a non-finite u fails")
"""The rule in words, as results and reports state it."""


def upright_and_still(tilts, v) -> np.ndarray:
    """Whether each sample is upright and still: tilts (..., n_links) rad, v (..., nq)."""
    return ((np.abs(np.asarray(tilts)).max(-1) <= TILT_TOL)
            & (np.abs(np.asarray(v)).max(-1) <= SPEED_TOL))


class Clock:
    """The rule's clock over n episodes sampled every dt s: `tick` each new sample (the start is
    not one), then `reached`, `held` (n,) bool and `reached_at` (n,), the index of the first
    sample of the first window held for HOLD_S (-1 where none)."""

    def __init__(self, n: int, dt: float):
        self.need = int(round(HOLD_S / dt))
        self.run = np.zeros(n, dtype=int)
        self.reached_at = np.full(n, -1)
        self.samples = 0

    def tick(self, ok) -> None:
        """Count the next sample of every episode, ``ok`` (n,) its `upright_and_still`."""
        self.samples += 1
        ok = np.asarray(ok, dtype=bool)
        self.run = np.where(ok, self.run + 1, 0)
        new = (self.run >= self.need) & (self.reached_at < 0)
        self.reached_at[new] = self.samples - self.need + 1

    @property
    def reached(self) -> np.ndarray:
        return self.reached_at >= 0

    @property
    def held(self) -> np.ndarray:
        return self.run >= self.need
