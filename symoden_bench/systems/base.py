"""The common `System`: an MJCF model stepped by MuJoCo's RK4, its coordinates, and its analytic
mechanics (M(q), V(q), g(q), bias forces, energy), batched over numpy arrays or torch tensors.

Subclasses (one module per system) read their physical parameters from the compiled MJCF model,
so the XML file is the one place they are written, and implement `mass_matrix`, `potential` and
`bias`; everything else derives from those three here.
"""

from __future__ import annotations

import functools
import math
import os
import re
import threading
from pathlib import Path
from typing import ClassVar

import mujoco
import numpy as np
from mujoco import rollout as _mj_rollout

from symoden_bench import _xp

_PACKAGE_DIR = Path(__file__).resolve().parent.parent


STATE_LIMIT = 1e6
"""The largest |q| (rad, m) and |v| (rad/s, m/s) `System.simulate` accepts or returns: far beyond
any motion of these systems (task ranges are within 2 pi and ~10 per s); a state past it is a
diverged simulation, reported with its sample and step."""


class ModelFileError(RuntimeError):
    """An MJCF file is missing, does not compile, or breaks the benchmark's modelling rules."""


def mjcf_dir() -> Path:
    """The folder of the MJCF models: inside the package in a wheel (``symoden_bench/mjcf``), at the
    repository root in a source checkout or an editable install (``mjcf/``)."""
    for candidate in (_PACKAGE_DIR / "mjcf", _PACKAGE_DIR.parent / "mjcf"):
        if (candidate / "pendulum.xml").is_file():
            return candidate
    raise ModelFileError(
        f"the MJCF models were not found in {_PACKAGE_DIR / 'mjcf'} (installed wheel) nor in "
        f"{_PACKAGE_DIR.parent / 'mjcf'} (source checkout): reinstall symoden-bench")


def mjcf_files(path: Path) -> list[Path]:
    """``path`` and every file it includes (recursively): all the bytes that define the model."""
    files, todo = [], [Path(path)]
    while todo:
        f = todo.pop()
        if f in files:
            continue
        files.append(f)
        text = f.read_text()
        todo += [f.parent / inc for inc in re.findall(r'<include\s+file="([^"]+)"', text)]
    return files


def _as_batch(name: str, a, width: int) -> np.ndarray:
    """``a`` as a float64 array of shape (B, width), checked finite."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (B, {width}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} has a non-finite entry at index {tuple(int(i) for i in bad)}")
    return arr


# the arrays of each analytic method, and the width of their last axis: a wrong one is a
# ValueError naming the shape, not a broadcast into nonsense (or an IndexError deep inside)
_WIDTHS = {"q": "nq", "v": "nq", "p": "nq", "u": "nu"}
_CHECKED = {"mass_matrix": "q", "potential": "q", "bias": "qv", "input_matrix": "q",
            "friction": "v", "inverse_mass_matrix": "q", "momentum": "qv", "velocity": "qp", "kinetic": "qv",
            "energy": "qv", "hamiltonian": "qp", "acceleration": "qvu", "observe": "qv",
            "mj_energy": "qv", "mj_mass_matrix": "q", "mj_bias": "qv", "mj_input_matrix": "q"}


def _shape_checked(method, names: str):
    @functools.wraps(method)
    def checked(self, *args, **kwargs):
        for name, a in zip(names, args):
            width = getattr(self, _WIDTHS[name])
            shape = tuple(getattr(a, "shape", np.shape(a)))
            if not shape or shape[-1] != width:
                raise ValueError(f"{self.name}.{method.__name__}: {name} must have shape "
                                 f"(..., {width}), got {shape}")
        return method(self, *args, **kwargs)
    checked._shape_checked = True
    return checked


class System:
    """A mechanical system with generalised coordinates q (nq,), velocities v = dq/dt (nq,),
    and nu control inputs u entering as g(q) u.

    Equations of motion: ``M(q) dv/dt + bias(q, v) = g(q) u`` with ``bias = C(q, v) v + dV/dq``
    (MuJoCo's ``qfrc_bias``). Analytic methods accept numpy float64 arrays or torch tensors of shape
    (..., nq) and broadcast over the leading dimensions.
    """

    name: ClassVar[str]
    coordinates: ClassVar[tuple[str, ...]]
    """Names of the generalised coordinates, in q order."""
    angular: ClassVar[tuple[bool, ...]]
    """Per coordinate: True for an angle (lives on S^1), False for a translation (on R)."""
    controls: ClassVar[tuple[str, ...]]
    """Names of the control inputs, in u order (the MJCF actuator order)."""

    def __init_subclass__(cls, **kwargs):
        """Every analytic method of every system checks its arrays' last axis (`_CHECKED`)."""
        super().__init_subclass__(**kwargs)
        for name, args in _CHECKED.items():
            method = cls.__dict__.get(name)
            if method is not None and not getattr(method, "_shape_checked", False):
                setattr(cls, name, _shape_checked(method, args))

    def __init__(self, xml_path: str | os.PathLike | None = None,
                 damping: tuple[float, ...] | None = None):
        path = Path(xml_path) if xml_path is not None else mjcf_dir() / f"{self.name}.xml"
        if not path.is_file():
            raise ModelFileError(f"MJCF file of system {self.name!r} not found: {path}")
        try:
            model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as e:
            raise ModelFileError(f"MJCF file {path} does not compile: {e}") from e
        self.xml_path = path
        self.model = model
        self._check_model()
        self.damping = np.zeros(model.nv)
        if damping is not None and np.any(np.asarray(damping) != 0):
            model = self.model = self._damped(path, damping)
        # an unstable step must surface as non-finite states (simulate raises), not as MuJoCo's
        # silent reset of the state to the model's default
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        self.nq: int = model.nq
        self.nu: int = model.nu
        self.timestep: float = float(model.opt.timestep)
        self._g = np.zeros((self.nq, self.nu))
        for a in range(self.nu):
            self._g[model.jnt_dofadr[model.actuator_trnid[a, 0]], a] = model.actuator_gear[a, 0]
        self._data = mujoco.MjData(model)
        self._read_parameters()
        self._lock = threading.Lock()
        self._pool = None
        self._pool_data: list[mujoco.MjData] = []

    # --- the model's rules -------------------------------------------------------------------
    def _check_model(self) -> None:
        m, where = self.model, f"MJCF file {self.xml_path}"
        problems = []
        if m.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:
            problems.append('the integrator must be "RK4"')
        if not m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_ENERGY:
            problems.append('energy must be enabled (<flag energy="enable"/>)')
        if m.nq != m.nv or m.nq != len(self.coordinates):
            problems.append(f"expected {len(self.coordinates)} joints {self.coordinates}, got nq={m.nq}")
        if m.nu != len(self.controls):
            problems.append(f"expected {len(self.controls)} actuators {self.controls}, got {m.nu}")
        for field in ("dof_damping", "dof_armature", "dof_frictionloss", "jnt_stiffness"):
            if np.any(getattr(m, field) != 0):
                problems.append(f"{field} must be zero")
        if np.any(m.actuator_ctrllimited):
            problems.append("controls must be unlimited (ctrllimited=false)")
        if np.any(m.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT) or np.any(
                m.actuator_biastype != mujoco.mjtBias.mjBIAS_NONE) or np.any(m.actuator_dyntype):
            problems.append("every actuator must be a plain motor on a joint")
        if problems:
            raise ModelFileError(f"{where}: " + "; ".join(problems))

    def _damped(self, path: Path, damping) -> mujoco.MjModel:
        """The MJCF model with linear joint damping ``damping`` (nq,), N s/m or N m s/rad: a
        variant compiled through MuJoCo's MjSpec from the same file, which stays unchanged."""
        d = np.asarray(damping, dtype=np.float64)
        if d.shape != (self.model.nv,) or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise ValueError(f"{self.name}: damping must be {self.model.nv} finite numbers >= 0, "
                             f"got {damping!r}")
        spec = mujoco.MjSpec.from_file(str(path))
        for joint, b in zip(spec.joints, d):
            coefficients = np.zeros_like(np.asarray(joint.damping, dtype=np.float64))
            coefficients.flat[0] = b                    # the linear term of the polynomial
            joint.damping = coefficients
        model = spec.compile()
        if not np.allclose(model.dof_damping, d, rtol=0, atol=0):
            raise ModelFileError(f"{path}: the damped variant's dof_damping is "
                                 f"{model.dof_damping}, not {d}")
        self.damping = d
        return model

    def _read_parameters(self) -> None:
        """Read the physical parameters from ``self.model`` (subclasses)."""
        raise NotImplementedError

    def _body(self, name: str) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)

    # --- coordinates ----------------------------------------------------------------------------
    @property
    def translational(self) -> tuple[int, ...]:
        """Indices of the translational coordinates (on R)."""
        return tuple(i for i, a in enumerate(self.angular) if not a)

    @property
    def angles(self) -> tuple[int, ...]:
        """Indices of the angular coordinates (on S^1)."""
        return tuple(i for i, a in enumerate(self.angular) if a)

    @property
    def fully_actuated(self) -> bool:
        return self.nu == self.nq and abs(np.linalg.det(self._g)) > 0

    # --- analytic mechanics -------------------------------------------------------------------
    def mass_matrix(self, q):
        """M(q), shape (..., nq, nq), kg / kg m^2."""
        raise NotImplementedError

    def potential(self, q):
        """V(q), shape (...), J; zero at the stable rest (hanging down)."""
        raise NotImplementedError

    def bias(self, q, v):
        """C(q, v) v + dV/dq, shape (..., nq): MuJoCo's ``qfrc_bias``."""
        raise NotImplementedError

    def input_matrix(self, q):
        """g(q), shape (..., nq, nu): generalised force per unit control (constant here)."""
        return _xp.constant_like(self._g, q, q.shape[:-1])

    def inverse_mass_matrix(self, q):
        """M^-1(q), shape (..., nq, nq)."""
        return _xp.inv(self.mass_matrix(q))

    def momentum(self, q, v):
        """p = M(q) v, shape (..., nq)."""
        return (self.mass_matrix(q) @ v[..., None])[..., 0]

    def velocity(self, q, p):
        """v = M^-1(q) p, shape (..., nq)."""
        return _xp.solve(self.mass_matrix(q), p)

    def kinetic(self, q, v):
        """T = v^T M(q) v / 2, shape (...), J."""
        return 0.5 * (v * self.momentum(q, v)).sum(-1)

    def energy(self, q, v):
        """Total energy H = T + V, shape (...), J."""
        return self.kinetic(q, v) + self.potential(q)

    def hamiltonian(self, q, p):
        """H(q, p) = p^T M^-1(q) p / 2 + V(q), shape (...), J."""
        return 0.5 * (p * self.velocity(q, p)).sum(-1) + self.potential(q)

    def friction(self, v):
        """The joints' damping force D v, shape (..., nq) (D = diag(``damping``), zero unless
        the system was loaded with damping): MuJoCo's ``-qfrc_passive``."""
        return v * _xp.constant_like(self.damping, v, ()) if self.damping.any() else v * 0

    def acceleration(self, q, v, u):
        """dv/dt = M^-1(q) (g(q) u - bias(q, v) - D v), shape (..., nq); u of shape (..., nu)."""
        force = (self.input_matrix(q) @ u[..., None])[..., 0] - self.bias(q, v) - self.friction(v)
        return _xp.solve(self.mass_matrix(q), force)

    # --- observations -------------------------------------------------------------------------
    def observe(self, q, v, kind: str = "embed"):
        """The observation x, shape (..., obs_dim), of states (q, v).

        ``"embed"``: (r, cos phi, sin phi, rdot, phidot): translations, the cosines of all angles,
        then their sines, then every velocity in q order. ``"qp"``: (q, p) with p = M(q) v.
        """
        if kind == "qp":
            return _xp.stack([*(q[..., i] for i in range(self.nq)),
                              *(self.momentum(q, v)[..., i] for i in range(self.nq))])
        if kind != "embed":
            raise ValueError(f"unknown observation kind {kind!r}: known are 'embed', 'qp'")
        mod = _xp.xp(q)
        parts = [q[..., i] for i in self.translational]
        parts += [mod.cos(q[..., i]) for i in self.angles]
        parts += [mod.sin(q[..., i]) for i in self.angles]
        parts += [v[..., i] for i in range(self.nq)]
        return _xp.stack(parts)

    def unobserve(self, x, kind: str = "embed"):
        """(q, v) from observations x (the inverse of `observe`); an angle comes from
        atan2(sin, cos), so a (cos, sin) pair off the unit circle still gives an angle."""
        n = self.nq
        if kind == "qp":
            q, p = x[..., :n], x[..., n:]
            return q, self.velocity(q, p)
        if kind != "embed":
            raise ValueError(f"unknown observation kind {kind!r}: known are 'embed', 'qp'")
        nr, m = len(self.translational), len(self.angles)
        cols = {}
        for k, i in enumerate(self.translational):
            cols[i] = x[..., k]
        for k, i in enumerate(self.angles):
            cols[i] = _xp.atan2(x[..., nr + m + k], x[..., nr + k])
        q = _xp.stack([cols[i] for i in range(n)])
        return q, x[..., nr + 2 * m:]

    def observation_names(self, kind: str = "embed") -> tuple[str, ...]:
        c = self.coordinates
        if kind == "qp":
            return (*c, *(("p",) if len(c) == 1 else (f"p_{n}" for n in c)))
        return (*(c[i] for i in self.translational), *(f"cos {c[i]}" for i in self.angles),
                *(f"sin {c[i]}" for i in self.angles), *(f"{n}dot" for n in c))

    # --- MuJoCo ---------------------------------------------------------------------------------
    def simulate(self, q0, v0, u, steps: int, dt: float | None = None):
        """Roll out the MJCF model with MuJoCo's RK4, batched over threads (`mujoco.rollout`).

        q0, v0: (B, nq) initial states. u: (B, nu) held for the whole rollout, or (B, steps, nu)
        piecewise constant, u[:, k] held over [k dt, (k+1) dt). dt: sample interval in s, a whole
        multiple of the model's timestep (default: one timestep).
        Returns (q, v), each (B, steps + 1, nq) float64, starting with q0, v0.
        """
        q0 = _as_batch("q0", q0, self.nq)
        v0 = _as_batch("v0", v0, self.nq)
        B = q0.shape[0]
        if v0.shape[0] != B:
            raise ValueError(f"q0 and v0 must have the same batch size, got {B} and {v0.shape[0]}")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
        substeps = self.substeps(dt)
        u = np.asarray(u, dtype=np.float64)
        if u.shape == (B, self.nu):
            u = np.broadcast_to(u[:, None, :], (B, steps, self.nu))
        elif u.shape != (B, steps, self.nu):
            raise ValueError(f"u must have shape (B, nu) = {(B, self.nu)} or (B, steps, nu) = "
                             f"{(B, steps, self.nu)}, got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError("u has a non-finite entry")
        for name, a in (("q0", q0), ("v0", v0)):
            if np.any(np.abs(a) > STATE_LIMIT):
                i = tuple(int(k) for k in np.argwhere(np.abs(a) > STATE_LIMIT)[0])
                raise ValueError(f"{name}[{i[0]}, {i[1]}] = {a[i]:.3g} is beyond the range of "
                                 f"states simulated, |{name[0]}| <= {STATE_LIMIT:g}")
        if np.any(np.abs(u) >= mujoco.mjMAXVAL):
            b, k, j = (int(i) for i in np.argwhere(np.abs(u) >= mujoco.mjMAXVAL)[0])
            raise ValueError(f"u of sample {b} at step {k} (actuator {j}) is {u[b, k, j]:.3g}, "
                             f"beyond the {mujoco.mjMAXVAL:g} MuJoCo accepts (it would zero it)")
        q = np.empty((B, steps + 1, self.nq))
        v = np.empty((B, steps + 1, self.nq))
        q[:, 0], v[:, 0] = q0, v0
        if steps == 0 or B == 0:
            return q, v
        m = self.model
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state0 = np.zeros((B, mujoco.mj_stateSize(m, spec)))
        state0[:, 1:1 + m.nq] = q0           # FULLPHYSICS state: time, qpos, qvel, ...
        state0[:, 1 + m.nq:1 + m.nq + m.nv] = v0
        control = np.repeat(u, substeps, axis=1)
        with self._lock:
            pool, datas = self._rollout_pool()
            for d in datas:
                for w in d.warning:
                    w.number = 0
            state, _ = pool.rollout(m, datas, state0, control, nstep=steps * substeps)
            warned = any(w.number for d in datas for w in d.warning)
        if warned:
            raise FloatingPointError(self._locate_warning(q0, v0, control, substeps))
        state = state[:, substeps - 1::substeps]
        q[:, 1:] = state[..., 1:1 + m.nq]
        v[:, 1:] = state[..., 1 + m.nq:1 + m.nq + m.nv]
        out = ~((np.abs(q) <= STATE_LIMIT).all(-1) & (np.abs(v) <= STATE_LIMIT).all(-1))
        if out.any():
            b, k = (int(i) for i in np.argwhere(out)[0])
            raise FloatingPointError(
                f"{self.name}: the simulation diverged: sample {b} at step {k} left the range of "
                f"states simulated, |q|, |v| <= {STATE_LIMIT:g} (q = {q[b, k]}, v = {v[b, k]})")
        return q, v

    def _locate_warning(self, q0, v0, control, substeps: int) -> str:
        """The first sample and step at which MuJoCo warns (and resets the state or zeroes the
        control), found by replaying the rollout one sample at a time."""
        m = self.model
        d = mujoco.MjData(m)
        for b in range(len(q0)):
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:] = q0[b], v0[b]
            for n in range(control.shape[1]):
                d.ctrl[:] = control[b, n]
                mujoco.mj_step(m, d)
                hit = [i for i, w in enumerate(d.warning) if w.number]
                if hit:
                    what = mujoco.mjtWarning(hit[0]).name.removeprefix("mjWARN_")
                    return (f"{self.name}: MuJoCo warned {what} (a NaN, infinite or huge value) "
                            f"in sample {b} at step {n // substeps}; the state left what MuJoCo "
                            f"can simulate (it resets it)")
        return f"{self.name}: MuJoCo warned during the rollout (the state was reset)"

    def substeps(self, dt: float | None) -> int:
        """Number of model timesteps in one sample interval dt (which must be a whole multiple)."""
        if dt is None:
            return 1
        if not (isinstance(dt, (int, float, np.number)) and math.isfinite(dt)):
            raise ValueError(f"dt must be a finite number of seconds, got {dt!r}")
        n = round(float(dt) / self.timestep)
        if not (dt > 0 and n >= 1 and math.isclose(n * self.timestep, dt, rel_tol=1e-9)):
            raise ValueError(f"dt = {dt!r} is not a positive multiple of the {self.name} model's "
                             f"timestep {self.timestep} s")
        return n

    def _rollout_pool(self):
        if self._pool is None:
            nthread = max(1, min(os.cpu_count() or 1, 16))
            self._pool = _mj_rollout.Rollout(nthread=nthread)
            self._pool_data = [mujoco.MjData(self.model) for _ in range(nthread)]
        return self._pool, self._pool_data

    def close(self) -> None:
        """Stop the rollout thread pool (it restarts on the next `simulate`)."""
        with self._lock:
            if self._pool is not None:
                self._pool.close()
                self._pool, self._pool_data = None, []

    def _forward(self, q, v=None):
        d = self._data
        d.qpos[:] = q
        d.qvel[:] = 0 if v is None else v
        d.ctrl[:] = 0
        mujoco.mj_forward(self.model, d)
        return d

    def mj_energy(self, q, v) -> np.ndarray:
        """MuJoCo's own total energy (``data.energy`` after ``mj_forward``), shape (B,). Its
        potential's zero is MuJoCo's (z = 0), not ours: it differs from `energy` by a constant."""
        q, v = _as_batch("q", q, self.nq), _as_batch("v", v, self.nq)
        return np.array([self._forward(qi, vi).energy.sum() for qi, vi in zip(q, v)])

    def mj_mass_matrix(self, q) -> np.ndarray:
        """MuJoCo's M(q) (``mj_fullM``), shape (B, nq, nq)."""
        q = _as_batch("q", q, self.nq)
        out = np.zeros((len(q), self.nq, self.nq))
        for qi, Mi in zip(q, out):
            mujoco.mj_fullM(self.model, self._forward(qi), Mi)
        return out

    def mj_bias(self, q, v) -> np.ndarray:
        """MuJoCo's ``qfrc_bias`` (Coriolis, centrifugal and gravity forces), shape (B, nq)."""
        q, v = _as_batch("q", q, self.nq), _as_batch("v", v, self.nq)
        return np.array([self._forward(qi, vi).qfrc_bias.copy() for qi, vi in zip(q, v)])

    def mj_input_matrix(self, q) -> np.ndarray:
        """MuJoCo's actuator moment arms as g(q), shape (B, nq, nu)."""
        q = _as_batch("q", q, self.nq)
        out = np.zeros((len(q), self.nq, self.nu))
        for qi, gi in zip(q, out):
            d = self._forward(qi)
            moment = np.zeros((self.nu, self.nq))
            mujoco.mju_sparse2dense(moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr,
                                    d.moment_colind)
            gi[:] = moment.T
        return out

    def __repr__(self) -> str:
        split = f"R^{len(self.translational)} x T^{len(self.angles)}"
        return (f"<System {self.name}: q = {self.coordinates} on {split}, u = {self.controls}, "
                f"timestep {self.timestep} s, {self.xml_path.name}>")


for _name, _args in _CHECKED.items():
    if _name in System.__dict__:
        setattr(System, _name, _shape_checked(System.__dict__[_name], _args))
