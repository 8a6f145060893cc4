"""The cartpole of tasks 3 and 5 (``mjcf/cartpole.xml``, ``mjcf/cartpole-fa.xml``): the
Barto-Sutton cart-pole of gymnasium's ``CartPoleEnv``, with the masses of the SymODEN paper.

| symbol | meaning                                 | value (docs/paper.md) |
|--------|-----------------------------------------|-----------------------|
| x      | cart position, m                        |                       |
| phi    | pole angle from upright, rad; > 0 leans toward +x |             |
| u[0]   | horizontal force on the cart, N         |                       |
| u[1]   | torque on the pole hinge, N m (``cartpole-fa`` only) |          |
| m_c    | cart mass, kg                           | 0.5                   |
| m_p    | pole mass, kg                           | 0.5                   |
| l      | hinge to the pole's centre of mass, m   | 0.5 (rod of 1 m)      |
| I_c    | pole inertia about its centre, kg m^2   | m_p (2 l)^2 / 12      |
| g      | gravity, m/s^2                          | 9.8                   |

M(q) = [[m_c + m_p, m_p l cos phi], [m_p l cos phi, I_c + m_p l^2]],
V(q) = m_p g l (1 + cos phi) (zero with the pole hanging down).
"""

from __future__ import annotations

from symoden_bench import _xp
from symoden_bench.systems.base import System


class Cartpole(System):
    name = "cartpole"
    coordinates = ("x", "phi")
    angular = (False, True)
    controls = ("force",)

    def _read_parameters(self) -> None:
        cart, pole = self._body("cart"), self._body("pole")
        self.m_c = float(self.model.body_mass[cart])
        self.m_p = float(self.model.body_mass[pole])
        self.l = float(self.model.body_ipos[pole, 2])
        self.I_c = float(self.model.body_inertia[pole, 1])
        self.gravity = float(-self.model.opt.gravity[2])

    def mass_matrix(self, q):
        mod = _xp.xp(q)
        off = self.m_p * self.l * mod.cos(q[..., 1])
        m11 = self.m_c + self.m_p + 0 * off
        m22 = self.I_c + self.m_p * self.l ** 2 + 0 * off
        return _xp.stack([_xp.stack([m11, off]), _xp.stack([off, m22])], axis=-2)

    def potential(self, q):
        return self.m_p * self.gravity * self.l * (1 + _xp.xp(q).cos(q[..., 1]))

    def bias(self, q, v):
        mod = _xp.xp(q)
        s = mod.sin(q[..., 1])
        return _xp.stack([-self.m_p * self.l * s * v[..., 1] ** 2,
                          -self.m_p * self.gravity * self.l * s])


class CartpoleFA(Cartpole):
    name = "cartpole-fa"
    controls = ("force", "hinge_torque")
