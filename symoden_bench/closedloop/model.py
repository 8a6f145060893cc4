"""What a controller needs from a model, for the true system and for a learned one alike, in the
coordinates (q, v = dq/dt) of the environment's system.

    >>> from symoden_bench.closedloop import ControlModel
    >>> truth = ControlModel.truth("cartpole")                  # analytic M, V, g and field
    >>> learned = ControlModel.learned(model, "cartpole")       # any family of task `cartpole`
    >>> qdot, vdot = learned.field(q, v, u)                     # (B, nq) each, torch float64
    >>> lin = learned.linearize()                               # A, B, u_eq about upright

Every method takes and returns torch float64 tensors batched over a leading dimension B: q, v
(B, nq) in rad or m (and per s), u (B, nu) in N or N m, energies (B,) in J (a learned model's
energy is the true one up to its scale and offset; only differences E - E_up enter the laws).
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from symoden_bench import tasks as _tasks
from symoden_bench.models.base import Geometry


@functools.lru_cache(maxsize=None)
def domain_task(domain: str) -> str:
    """The learning task (symoden_bench.tasks) whose coordinates ``domain``'s environments of
    `symoden_bench.envs` observe (their task's ``benchmark_task``)."""
    from symoden_bench import envs
    env_tasks = [t for d, t in envs.ALL_TASKS if d == domain]
    if not env_tasks:
        raise ValueError(f"unknown domain {domain!r}; known: "
                         f"{', '.join(dict.fromkeys(d for d, _ in envs.ALL_TASKS))}")
    return envs.load(domain, env_tasks[0]).task.benchmark_task

Q_UP = {"pendulum": (math.pi,), "cartpole": (0.0, 0.0), "acrobot": (math.pi, 0.0),
        "cartpole-fa": (0.0, 0.0), "acrobot-fa": (math.pi, 0.0)}
"""The upright equilibrium q* of each domain, rad or m."""

CAPABILITIES = ("field", "energy", "shaping")
"""What a model can give: ``field`` (every family), ``energy`` (H, or V and M_inv) and
``shaping`` (an energy and the input matrix g, what energy shaping's law takes)."""


def capabilities_of(exposes) -> frozenset[str]:
    """The CAPABILITIES a family exposing ``exposes`` (e.g. {"H", "M_inv"}) gives."""
    exposes = set(exposes)
    caps = {"field"}
    if "H" in exposes or {"V", "M_inv"} <= exposes:
        caps.add("energy")
        if "g" in exposes:
            caps.add("shaping")
    return frozenset(caps)


class ModelLacks(ValueError):
    """A model cannot give what a controller needs (raised before any step)."""


class TaskMismatch(ValueError):
    """A model of one task was offered for a domain that observes another."""


def wrap(a):
    """Angles into (-pi, pi], rad (numpy or torch)."""
    return math.pi - (math.pi - a) % (2 * math.pi)


@dataclass
class Linearization:
    """The field linearized about upright: d(dq, dv)/dt = A (dq, dv) + B du, with dq = q - q*
    (angles wrapped), dv = v, du = u - u_eq. A (2 nq, 2 nq), B (2 nq, nu), u_eq (nu,), q_up (nq,);
    ``residual``: |dv/dt| at (q*, 0, u_eq), how far from an equilibrium the model's upright is."""

    A: np.ndarray
    B: np.ndarray
    u_eq: np.ndarray
    q_up: np.ndarray
    residual: float


class ControlModel:
    """A model behind a controller, in (q, v) coordinates of ``domain``'s system.

    Build it with `truth` (analytic physics) or `learned` (a trained `VectorField` of the
    domain's task). ``capabilities`` says which of CAPABILITIES it has; `require` refuses a
    controller whose needs it lacks.
    """

    def __init__(self, domain: str, family: str, capabilities: frozenset[str]):
        self.task = _tasks.get(domain_task(domain))
        self.domain, self.family, self.capabilities = domain, family, frozenset(capabilities)
        self.sys = self.task.sys
        self.geometry = Geometry.of(self.task)
        self.nq, self.nu, self.dt = self.sys.nq, self.sys.nu, self.task.dt
        self.q_up = np.array(Q_UP[domain], dtype=np.float64)
        self.angular = np.array(self.sys.angular, dtype=bool)

    # --- constructors ---------------------------------------------------------------------------
    @classmethod
    def truth(cls, domain: str) -> "ControlModel":
        """The true system's analytic M, V, g, energy and field: the benchmark's ceiling."""
        return _Truth(domain)

    @classmethod
    def learned(cls, model, domain: str) -> "ControlModel":
        """A trained model (any family) of ``domain``'s task; copied to float64, the caller's
        model is left as it is."""
        return _Learned(model, domain)

    def require(self, needs, controller: str) -> None:
        """Raise ModelLacks (one line) unless the model has every capability in ``needs``."""
        missing = sorted(set(needs) - self.capabilities)
        if missing:
            what = {"energy": "an energy (H, or V and M_inv)", "field": "a vector field",
                    "shaping": "an energy and an input matrix g"}
            raise ModelLacks(f"{controller} needs {' and '.join(what[m] for m in missing)}; the "
                             f"{self.family!r} model of {self.task.name} has none")

    # --- what controllers call ------------------------------------------------------------------
    def field(self, q, v, u):
        """(dq/dt, dv/dt), each (B, nq), at q, v (B, nq) under u (B, nu)."""
        raise NotImplementedError

    def field_x(self, x, u):
        """dx/dt (B, obs_dim) in the task's observation coordinates x (B, obs_dim), in x's
        dtype (float64, or float32 for cheaper MPC rollouts)."""
        raise NotImplementedError

    def energy(self, q, v):
        """Total energy (B,), J."""
        raise NotImplementedError

    def energy_and_dv(self, q, v):
        """E (B,) and dE/dv (B, nq) by autograd, numpy, at q, v (B, nq) torch float64."""
        v = v.clone().requires_grad_(True)
        with torch.enable_grad():
            E = self.energy(q, v)
            dE, = torch.autograd.grad(E.sum(), v)
        return E.detach().numpy(), dE.numpy()

    def potential_grad(self, q):
        """dV/dq (B, nq) numpy, V(q) = E(q, 0) the energy at rest, at q (B, nq) torch float64."""
        q = q.clone().requires_grad_(True)
        with torch.enable_grad():
            dV, = torch.autograd.grad(self.energy(q, torch.zeros_like(q)).sum(), q)
        return dV.numpy()

    def input_matrix(self, q):
        """g(q) (B, nq, nu): how u enters dp/dt, in the model's energy units (the truth's g
        over beta for a model of velocity data), at q (B, nq) torch float64."""
        raise NotImplementedError

    @functools.cached_property
    def unit(self) -> float:
        """`energy_unit`, computed once."""
        return self.energy_unit()

    def energy_unit(self, n: int = 256, seed: int = 0) -> float:
        """s, the model's energy per true joule, from the power its input does: the model's
        dE/dt per unit u (dE/dv . d(dv/dt)/du) against the actuator's g^T dq/dt (g the MJCF's
        constant input matrix, a rule of the task rather than something learned), by least
        squares over n states drawn in the task's training ranges. 1 for the truth, 1 / beta for
        a model of velocity data whose E is E_true / beta + c (SymODEN's scale)."""
        q, v = (torch.tensor(a) for a in self.task.sample_initial(np.random.default_rng(seed), n))
        _, dE = self.energy_and_dv(q, v)
        _, b = self.control_gain(q, v)
        rate = power_per_u(dE, b.numpy())
        power = power_per_u(v.numpy(), self.sys.input_matrix(q.numpy()))
        return float((rate * power).sum() / (power * power).sum())

    def energy_up(self) -> float:
        """The energy at rest upright, J: the swing-up's target."""
        q = torch.tensor(self.q_up[None], dtype=torch.float64)
        return float(self.energy(q, torch.zeros_like(q))[0])

    def control_gain(self, q, v):
        """(a0, b): dv/dt = a0 + b u as the field gives it about u = 0 (exact for a
        control-affine field): a0 (B, nq), b (B, nq, nu) = d(dv/dt)/du by autograd."""
        u = torch.zeros(q.shape[0], self.nu, dtype=torch.float64, requires_grad=True)
        with torch.enable_grad():
            _, vdot = self.field(q, v, u)
            b = torch.stack([torch.autograd.grad(vdot[:, i].sum(), u, retain_graph=True)[0]
                             for i in range(self.nq)], dim=1)
        return vdot.detach(), b.detach()

    def linearize(self, newton: int = 4) -> Linearization:
        """A, B by reverse-mode autograd Jacobians (torch.func.jacrev) of the field in (q, v)
        about (q*, 0, u_eq); u_eq from the model (Gauss-Newton on dv/dt = 0, least squares for an
        underactuated system)."""
        q0 = torch.tensor(self.q_up, dtype=torch.float64)
        v0 = torch.zeros(self.nq, dtype=torch.float64)
        u = torch.zeros(self.nu, dtype=torch.float64)

        def f(q, v, u):
            qdot, vdot = self.field(q[None], v[None], u[None])
            return torch.cat([qdot[0], vdot[0]])

        for _ in range(newton):
            J_u = _jacobian(f, (q0, v0, u))[2][self.nq:]
            r = f(q0, v0, u).detach()[self.nq:]
            u = u - torch.linalg.lstsq(J_u, r[:, None]).solution[:, 0]
        J_q, J_v, J_u = (j.detach().numpy() for j in _jacobian(f, (q0, v0, u)))
        residual = float(f(q0, v0, u).detach()[self.nq:].abs().max())
        return Linearization(A=np.concatenate([J_q, J_v], axis=1), B=J_u,
                             u_eq=u.detach().numpy(), q_up=self.q_up.copy(), residual=residual)

    def to_qv(self, x):
        """(q, v) (B, nq) each of observations x (B, obs_dim); numpy or torch."""
        return self.task.unobserve(x)

    def observe(self, q, v):
        return self.task.observe(q, v)


def power_per_u(dE_dv, b):
    """dE/dt per unit u (B, nu), in E's units per s per u: dE/dv (B, nq) . d(dv/dt)/du
    (B, nq, nu), numpy; with dE/dv = dq/dt and b = g, the actuator's power g^T dq/dt."""
    return np.einsum("bi,bij->bj", dE_dv, b)


def _jacobian(f, args):
    """Jacobians of f with respect to each of ``args``: torch.func.jacrev, or autograd's
    reverse mode where a model's custom autograd.Functions do not support torch.func (the
    project's closed-form MLP derivatives)."""
    try:
        return torch.func.jacrev(f, argnums=tuple(range(len(args))))(*args)
    except RuntimeError as e:
        if "functorch" not in str(e) and "setup_context" not in str(e):
            raise
        return torch.autograd.functional.jacobian(f, args)


class _Truth(ControlModel):
    def __init__(self, domain):
        super().__init__(domain, "truth", frozenset(CAPABILITIES))

    def energy_unit(self, n: int = 256, seed: int = 0) -> float:
        return 1.0

    def input_matrix(self, q):
        return torch.tensor(np.array(self.sys.input_matrix(q.numpy())))

    def field(self, q, v, u):
        return v, self.sys.acceleration(q, v, u)

    def field_x(self, x, u):
        q, v = self.task.unobserve(x)
        y, _ = self.geometry.split(x)
        return torch.cat([self.geometry.y_rate(y, v), self.sys.acceleration(q, v, u)], dim=-1)

    def energy(self, q, v):
        return self.sys.energy(q, v)


class _Learned(ControlModel):
    def __init__(self, model, domain):
        fam = getattr(model, "family", type(model).__name__)
        task = _tasks.get(domain_task(domain))
        geometry = getattr(model, "geometry", None)
        if geometry != Geometry.of(task):
            raise TaskMismatch(f"the {fam!r} model's geometry {geometry} is not that of "
                               f"{task.name} (domain {domain}): a model of another task")
        exposes = set(getattr(type(model), "exposes", ()))
        if not hasattr(model, "hamiltonian"):
            exposes.discard("H")
        super().__init__(domain, fam, capabilities_of(exposes))
        self.model = copy.deepcopy(model).double().eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self._copies = {}

    def field_x(self, x, u):
        if x.dtype == torch.float64:
            return self.model(x, u)
        if x.dtype not in self._copies:                 # e.g. float32 MPC rollouts
            self._copies[x.dtype] = copy.deepcopy(self.model).to(x.dtype)
        return self._copies[x.dtype](x, u)

    def field(self, q, v, u):
        G = self.geometry
        x = self.task.observe(q, v)
        xdot = self.model(x, u)
        y, ydot = x[..., :G.dy], xdot[..., :G.dy]
        n, m = G.n, G.m
        cos, sin = y[..., n:n + m], y[..., n + m:]
        # through the observation: dphi/dt = cos * d(sin)/dt - sin * d(cos)/dt on the circle
        phidot = cos * ydot[..., n + m:] - sin * ydot[..., n:n + m]
        qdot_parts = torch.cat([ydot[..., :n], phidot], dim=-1)
        # back into q order (translations first is the geometry's rule, so this is q order)
        return qdot_parts, xdot[..., G.dy:]

    def input_matrix(self, q):
        y = self.task.observe(q, torch.zeros_like(q))[..., :self.geometry.dy]
        return self.model.input_matrix(y)

    def energy(self, q, v):
        x = self.task.observe(q, v)
        if hasattr(self.model, "hamiltonian"):
            return self.model.hamiltonian(x)
        y, _ = self.geometry.split(x)
        M = torch.linalg.inv(self.model.M_inv_net(y))
        return 0.5 * (v * (M @ v[..., None])[..., 0]).sum(-1) + self.model.potential(y)
