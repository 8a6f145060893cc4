"""The pendulum of tasks 1 and 2 (``mjcf/pendulum.xml``).

| symbol | meaning                        | value (docs/paper.md) |
|--------|--------------------------------|-----------------------|
| q      | angle from hanging down, rad   |                       |
| u      | torque at the pivot, N m       |                       |
| m      | mass, kg                       | 1                     |
| l_c    | pivot to centre of mass, m     | 0.5 (rod of 1 m)      |
| I_c    | inertia about the centre, kg m^2 | 1/12                |
| g      | gravity, m/s^2                 | 10                    |

M = I_c + m l_c^2 = 1/3, V = m g l_c (1 - cos q) = 5 (1 - cos q), g(q) = 1,
so q'' = -15 sin q + 3 u and H = 1.5 p^2 + 5 (1 - cos q).
"""

from __future__ import annotations

from symoden_bench import _xp
from symoden_bench.systems.base import System


class Pendulum(System):
    name = "pendulum"
    coordinates = ("q",)
    angular = (True,)
    controls = ("torque",)

    def _read_parameters(self) -> None:
        b = self._body("pole")
        self.m = float(self.model.body_mass[b])
        self.l_c = float(-self.model.body_ipos[b, 2])
        self.I_c = float(self.model.body_inertia[b, 1])
        self.gravity = float(-self.model.opt.gravity[2])

    def mass_matrix(self, q):
        return _xp.constant_like(_xp.np.array([[self.I_c + self.m * self.l_c ** 2]]), q,
                                 q.shape[:-1])

    def potential(self, q):
        return self.m * self.gravity * self.l_c * (1 - _xp.xp(q).cos(q[..., 0]))

    def bias(self, q, v):
        return self.m * self.gravity * self.l_c * _xp.xp(q).sin(q)
