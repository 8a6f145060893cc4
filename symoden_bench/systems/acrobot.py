"""The acrobot of tasks 4 and 6 (``mjcf/acrobot.xml``, ``mjcf/acrobot-fa.xml``): gymnasium's
``AcrobotEnv`` with its "book" dynamics (the equations of its ``_dsdt``).

| symbol  | meaning                                      | value (docs/paper.md) |
|---------|----------------------------------------------|-----------------------|
| q1      | shoulder angle from hanging down, rad        |                       |
| q2      | elbow angle, relative to link 1, rad         |                       |
| u[0]    | torque on the elbow, N m                     |                       |
| u[1]    | torque on the shoulder, N m (``acrobot-fa`` only) |                  |
| m1, m2  | link masses, kg                              | 1, 1                  |
| l1      | length of link 1, m                          | 1                     |
| lc1, lc2| joint to centre of mass, m                   | 0.5, 0.5              |
| I1, I2  | inertia about the centres of mass, kg m^2    | 1, 1                  |
| g       | gravity, m/s^2                               | 9.8                   |

M11 = I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2), M12 = I2 + m2 (lc2^2 + l1 lc2 cos q2),
M22 = I2 + m2 lc2^2; V = g [(m1 lc1 + m2 l1)(1 - cos q1) + m2 lc2 (1 - cos(q1 + q2))].
"""

from __future__ import annotations

from symoden_bench import _xp
from symoden_bench.systems.base import System


class Acrobot(System):
    name = "acrobot"
    coordinates = ("q1", "q2")
    angular = (True, True)
    controls = ("elbow",)

    def _read_parameters(self) -> None:
        m = self.model
        b1, b2 = self._body("link1"), self._body("link2")
        self.m1, self.m2 = float(m.body_mass[b1]), float(m.body_mass[b2])
        self.l1 = float(-m.body_pos[b2, 2])
        self.lc1, self.lc2 = float(-m.body_ipos[b1, 2]), float(-m.body_ipos[b2, 2])
        self.I1, self.I2 = float(m.body_inertia[b1, 1]), float(m.body_inertia[b2, 1])
        self.gravity = float(-m.opt.gravity[2])

    def mass_matrix(self, q):
        c2 = _xp.xp(q).cos(q[..., 1])
        m2, l1, lc2 = self.m2, self.l1, self.lc2
        m11 = self.I1 + self.I2 + self.m1 * self.lc1 ** 2 + m2 * (l1 ** 2 + lc2 ** 2 + 2 * l1 * lc2 * c2)
        m12 = self.I2 + m2 * (lc2 ** 2 + l1 * lc2 * c2)
        m22 = self.I2 + m2 * lc2 ** 2 + 0 * c2
        return _xp.stack([_xp.stack([m11, m12]), _xp.stack([m12, m22])], axis=-2)

    def potential(self, q):
        cos = _xp.xp(q).cos
        q1, q2 = q[..., 0], q[..., 1]
        return self.gravity * ((self.m1 * self.lc1 + self.m2 * self.l1) * (1 - cos(q1))
                               + self.m2 * self.lc2 * (1 - cos(q1 + q2)))

    def bias(self, q, v):
        sin = _xp.xp(q).sin
        q1, q2, v1, v2 = q[..., 0], q[..., 1], v[..., 0], v[..., 1]
        h = self.m2 * self.l1 * self.lc2 * sin(q2)
        g12 = self.m2 * self.lc2 * self.gravity * sin(q1 + q2)
        g1 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.gravity * sin(q1) + g12
        return _xp.stack([-h * (2 * v1 * v2 + v2 ** 2) + g1, h * v1 ** 2 + g12])


class AcrobotFA(Acrobot):
    name = "acrobot-fa"
    controls = ("elbow", "shoulder")
