"""Any serial arm from its URDF: rigid-body dynamics by Pinocchio (paper eq. 9).

    arm = UrdfArm.from_urdf("configs/urdf/arm6.urdf",
                            ["base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_roll", "wrist_pitch", "tool_roll"],
                            gravity_m_s2=9.81, task_axes="xyz")

Conventions
-----------
* Joints are the URDF's revolute joints, in the order of ``joint_names`` (the
  config's [[joints]] order); every actuated joint of the URDF must be named, no
  other. q, q', torques and the rows of every matrix follow that order.
* Gravity acts along ``gravity_axis`` (default world -z, the ROS convention) with
  magnitude ``gravity_m_s2``. ``configs/urdf/two_link.urdf`` puts TwoLink's arm
  plane in the world x-z plane (joints about -y) so that the default axis is
  TwoLink's -y and ``task_axes="xz"`` is TwoLink's (x, y) tip position.
* U(q) = -sum_i m_i g . c_i(q), zero with every centre of mass at the height of
  the world origin (for two_link.urdf: TwoLink's "zero with every link horizontal").
* Friction is ArmModel's: D q' + F_c tanh(q'/v), per joint. ``viscous`` /
  ``coulomb`` default to the URDF's ``<dynamics damping= friction=>`` (0 if absent).

Regressor
---------
Pinocchio's joint-torque regressor gives RNEA(q, v, a) = H a + c(q, v) + g =
Y_rnea(q, v, a) pi, with pi the 10 inertial parameters per body
[m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz] (first moments m c and the inertia
about the joint frame's origin, in the joint frame). The velocity terms are the
quadratic form of the symmetric bilinear form B(x, y) = C(q, x) y with C built
from Christoffel symbols, so by polarisation, with x = q', y = q_r':

    H q_r'' + C(q, q') q_r' + g(q)
        = 2 Y_rnea(q, (x + y)/sqrt(8), q_r''/2) - Y_rnea(q, (x - y)/2, 0)

(2 [H q_r''/2 + B(x+y, x+y)/8 + g] - [B(x-y, x-y)/4 + g]: g once, B(x, y) exactly).
The code evaluates the equivalent Y_rnea(q, (x + y)/2, q_r'') - Y0_rnea(q, (x - y)/2, 0)
with Y0 the regressor of a gravity-free copy of the model: two regressor calls, no scaling.

Base parameters: of the 10 N columns only an independent set is kept. At
construction a stack of full regressors at random states (fixed seed) is
orthogonalised column by column in body order (base to tip); a column inside the span of the ones before it is dependent and its
parameter regroups into them, the classical result (a distal link's mass adds
l^2 m to the proximal link's inertia and l m to its first moment). So
Y_full = Y_base P exactly, with P = [I | K] (columns permuted) and
a_base = P pi. Combined base parameters are named with a trailing "+", see
:meth:`UrdfArm.base_parameter_expressions`. The selection is made once per URDF
and shared by :meth:`UrdfArm.with_tip_mass` copies (the regressor does not depend
on the inertial parameters), so a_hat keeps its meaning when a payload attaches.

An instance owns one ``pinocchio.Data`` work area: use one instance per thread.
"""
from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from arm_model.base import ArmModel, PhysicalParameters

#: Pinocchio's order of a body's inertial parameters (Inertia.toDynamicParameters)
INERTIAL_PARAMETERS = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
#: tip frames looked up, in order, when ``tip_frame`` is None
DEFAULT_TIP_FRAMES = ("tool0", "tip", "ee_link", "end_effector")
_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True, slots=True)
class JointLimits:
    """One joint's limits from the URDF's ``<limit>`` and, where it has one, its
    ``<safety_controller>`` (ROS's soft limits; for the safety layer)."""

    name: str
    lower_rad: float
    upper_rad: float
    velocity_rad_s: float
    effort_nm: float
    soft_lower_rad: float | None = None
    soft_upper_rad: float | None = None
    k_position: float | None = None  # 1/s
    k_velocity: float | None = None  # N·m·s/rad


@dataclass(frozen=True)
class BaseParameters:
    """The base-parameter selection: a_base = projection @ pi, Y_full = Y_base @ projection."""

    columns: np.ndarray  # indices of the independent full-regressor columns, increasing
    projection: np.ndarray  # len(columns) x 10 N
    names: tuple[str, ...]
    expressions: tuple[str, ...]
    #: smallest relative residual of a kept column, largest of a dropped one (the rank gap)
    kept_min_residual: float
    dropped_max_residual: float


def _safety_controllers(path: Path) -> dict[str, dict]:
    """Each joint's ``<safety_controller soft_lower_limit soft_upper_limit k_position
    k_velocity>`` (Pinocchio does not read it), as JointLimits keyword arguments."""
    import xml.etree.ElementTree as ET
    keys = {"soft_lower_limit": "soft_lower_rad", "soft_upper_limit": "soft_upper_rad",
            "k_position": "k_position", "k_velocity": "k_velocity"}
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{path}: cannot read the URDF: {e}") from None
    out = {}
    for joint in root.findall("joint"):  # the robot's joints (not a <transmission>'s)
        sc = joint.find("safety_controller")
        if sc is None:
            continue
        where = f"{path}: joint {joint.get('name')!r}: <safety_controller>"
        if sc.get("k_velocity") is None:
            raise ValueError(f"{where} needs k_velocity (the URDF specification requires it)")
        try:
            values = {ours: float(sc.get(theirs)) for theirs, ours in keys.items() if sc.get(theirs) is not None}
        except ValueError:
            raise ValueError(f"{where} needs numbers, got {dict(sc.attrib)}") from None
        if values.get("k_position", 0.0) < 0 or values["k_velocity"] < 0:
            raise ValueError(f"{where}: k_position and k_velocity must not be negative, got {dict(sc.attrib)}")
        out[joint.get("name")] = values
    return out


class UrdfArm(ArmModel):
    """A serial arm of revolute joints described by a URDF (see the module docstring)."""

    def __init__(self, model: pin.Model, joint_names: Sequence[str], gravity_m_s2: float = 9.81,
                 viscous: float | Sequence[float] | None = None, coulomb: float | Sequence[float] | None = None,
                 coulomb_velocity_rad_s: float = 0.01, *, gravity_axis: Sequence[float] = (0.0, 0.0, -1.0),
                 tip_frame: str | None = None, task_axes: str | Sequence[str] = (),
                 source: str = "<pinocchio model>", safety_controllers: dict[str, dict] | None = None):
        """Wrap a Pinocchio model (built from a URDF: use :meth:`from_urdf`). The model is copied.
        ``safety_controllers``: per joint name, the keys of its URDF ``<safety_controller>``."""
        model = pin.Model(model)
        self.source = str(source)
        self.joint_names = list(joint_names)
        self.n = len(self.joint_names)
        ids = self._joint_ids(model)
        self.gravity_m_s2 = float(gravity_m_s2)
        axis = np.asarray(gravity_axis, dtype=float)
        if axis.shape != (3,) or not np.linalg.norm(axis) > 0:
            raise ValueError(f"{self.source}: gravity_axis must be a nonzero 3-vector, got {gravity_axis!r}")
        model.gravity = pin.Motion(np.r_[self.gravity_m_s2 * axis / np.linalg.norm(axis), 0.0, 0.0, 0.0])
        if np.any(model.armature != 0):
            raise ValueError(f"{self.source}: rotor armature is not supported (the torque regressor omits it)")
        self.coulomb_velocity_rad_s = float(coulomb_velocity_rad_s)
        iv = np.array([model.joints[j].idx_v for j in ids])
        self.viscous = self._per_joint("viscous", viscous, model.damping[iv])
        self.coulomb = self._per_joint("coulomb", coulomb, model.friction[iv])
        safety = safety_controllers or {}
        self.limits = [JointLimits(name, float(model.lowerPositionLimit[i]), float(model.upperPositionLimit[i]),
                                   float(model.velocityLimit[i]), float(model.effortLimit[i]),
                                   **safety.get(name, {}))
                       for name, i in zip(self.joint_names, iv)]
        # config order <-> Pinocchio's (depth-first) order: x_pin = x[_to_pin], y_cfg = y_pin[_perm]
        self._perm = None if np.array_equal(iv, np.arange(self.n)) else iv
        self._to_pin = None if self._perm is None else np.argsort(iv)
        self._tip = self._tip_frame(model, tip_frame)
        self._axes = self._task_axes(task_axes)
        self.task_dims = len(self._axes)
        self.body_names = [self._body_name(model, j) for j in range(1, model.njoints)]
        self.payload_kg = 0.0
        self._zero = np.zeros(self.n)
        self._lower = np.tril_indices(self.n, -1)  # Pinocchio's CRBA fills the upper triangle
        self._set_model(model)
        self._base = self._identify()
        # Y_base (rows in config order) as one gather from the full regressor's buffer; with friction
        # the gather reads [Y_full.ravel(), 0, q_r'] so that the D q_r' columns come in the same take
        rows = np.arange(self.n) if self._perm is None else self._perm
        size = self.n * 10 * (model.njoints - 1)
        self._flat = (rows[:, None] * (10 * (model.njoints - 1)) + self._base.columns[None, :]).ravel()
        diag = np.where(np.eye(self.n, dtype=bool), size + 1 + np.arange(self.n)[:, None], size)
        self._flat_friction = np.concatenate([self._flat.reshape(self.n, -1), diag], axis=1).ravel()
        self._zero1 = np.zeros(1)
        self._update_parameters()

    @classmethod
    def from_urdf(cls, path: str | Path, joint_names: Sequence[str], gravity_m_s2: float = 9.81,
                  viscous: float | Sequence[float] | None = None, coulomb: float | Sequence[float] | None = None,
                  coulomb_velocity_rad_s: float = 0.01, *, gravity_axis: Sequence[float] = (0.0, 0.0, -1.0),
                  tip_frame: str | None = None, task_axes: str | Sequence[str] = ()) -> UrdfArm:
        """The arm of the URDF at ``path``.

        joint_names: the URDF's revolute joints, all of its actuated joints, in the
            order q uses (the config's [[joints]] order).
        gravity_m_s2: magnitude [m/s²] along ``gravity_axis`` (world frame; default -z).
        viscous, coulomb: D [N·m·s/rad] and F_c [N·m], a number or one per joint;
            None takes the URDF's <dynamics damping= friction=>.
        coulomb_velocity_rad_s: v in F_c tanh(q'/v).
        tip_frame: the end effector's frame (a URDF link or fixed joint), where
            :meth:`with_tip_mass` attaches its point mass; None looks for
            tool0, tip, ee_link, end_effector, in that order.
        task_axes: which of the tip's world coordinates x, y, z form the task
            space ("xz", ("x", "y", "z"), ...); empty: no task space.

        Raises ValueError (one line, naming the file) for a missing or unreadable
        URDF, a joint that does not match, a missing tip frame or bad axes."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: URDF file not found")
        safety = _safety_controllers(path)  # first: its errors say more than urdfdom's
        try:
            model = pin.buildModelFromUrdf(str(path))
        except Exception as e:  # noqa: BLE001 - Pinocchio raises bare RuntimeErrors/ValueErrors
            raise ValueError(f"{path}: cannot read the URDF: {str(e).strip().splitlines()[0] if str(e) else e!r}") \
                from None
        return cls(model, joint_names, gravity_m_s2, viscous, coulomb, coulomb_velocity_rad_s,
                   gravity_axis=gravity_axis, tip_frame=tip_frame, task_axes=task_axes, source=str(path),
                   safety_controllers=safety)

    # -- construction helpers ----------------------------------------------
    def _joint_ids(self, model: pin.Model) -> list[int]:
        actuated = [model.names[j] for j in range(1, model.njoints)]
        for i, name in enumerate(self.joint_names):
            if self.joint_names.index(name) != i:
                raise ValueError(f"{self.source}: joint {name!r} is named twice")
            if name not in actuated:
                raise ValueError(f"{self.source}: joint {name!r} is not an actuated joint of the URDF "
                                 f"(it has: {', '.join(actuated) or 'none'})")
        extra = [name for name in actuated if name not in self.joint_names]
        if extra:
            raise ValueError(f"{self.source}: actuated joint {extra[0]!r} of the URDF is not among the configured "
                             f"joints ({', '.join(self.joint_names)})")
        ids = [model.getJointId(name) for name in self.joint_names]
        for name, j in zip(self.joint_names, ids):
            joint = model.joints[j]
            if joint.shortname() not in _REVOLUTE or joint.nq != 1:
                raise ValueError(f"{self.source}: joint {name!r} is not revolute ({joint.shortname()}); "
                                 "UrdfArm takes revolute joints with limits (a 'continuous' joint: give it limits)")
        return ids

    def _per_joint(self, what: str, value, default: np.ndarray) -> np.ndarray:
        if value is None:
            return np.array(default, dtype=float)
        out = np.broadcast_to(np.asarray(value, dtype=float), (self.n,)).copy() if np.ndim(value) == 0 \
            else np.asarray(value, dtype=float)
        if out.shape != (self.n,) or np.any(out < 0):
            raise ValueError(f"{self.source}: {what} must be one number >= 0 or {self.n} of them, got {value!r}")
        return out

    def _tip_frame(self, model: pin.Model, name: str | None) -> int | None:
        if name is not None:
            if not model.existFrame(name):
                raise ValueError(f"{self.source}: tip frame {name!r} is not a link or joint of the URDF")
            return model.getFrameId(name)
        for candidate in DEFAULT_TIP_FRAMES:
            if model.existFrame(candidate):
                return model.getFrameId(candidate)
        return None

    def _task_axes(self, axes) -> np.ndarray:
        axes = list(axes)
        if any(a not in ("x", "y", "z") for a in axes) or len(set(axes)) != len(axes):
            raise ValueError(f"{self.source}: task_axes must be distinct axes among x, y, z, got {axes!r}")
        if axes and self._tip is None:
            raise ValueError(f"{self.source}: task axes need a tip frame; the URDF has none of "
                             f"{', '.join(DEFAULT_TIP_FRAMES)}: pass tip_frame")
        return np.array(["xyz".index(a) for a in axes], dtype=int)

    @staticmethod
    def _body_name(model: pin.Model, joint_id: int) -> str:
        for frame in model.frames:
            if frame.type == pin.FrameType.BODY and frame.parentJoint == joint_id:
                return frame.name
        return model.names[joint_id]

    def _set_model(self, model: pin.Model) -> None:
        self._model = model
        self._data = model.createData()
        # the regressor's second call: same kinematics, no gravity (the regressor never depends on
        # the inertial parameters, so payload copies could share it; each gets its own Data)
        self._model0 = pin.Model(model)
        self._model0.gravity = pin.Motion.Zero()
        self._data0 = self._model0.createData()

    def _update_parameters(self) -> None:
        self._pi = np.concatenate([self._model.inertias[j].toDynamicParameters()
                                   for j in range(1, self._model.njoints)])
        self._a = self._base.projection @ self._pi

    def _identify(self, samples: int = 60, seed: int = 20240917, tol: float = 1e-8) -> BaseParameters:
        """Independent regressor columns (in body order) and how the others regroup into them."""
        model, data = self._model, self._data
        rng = np.random.default_rng(seed)
        W = np.vstack([pin.computeJointTorqueRegressor(model, data, rng.uniform(-math.pi, math.pi, model.nq),
                                                       rng.standard_normal(model.nv), rng.standard_normal(model.nv))
                       for _ in range(max(samples, 2 * 10 * (model.njoints - 1) // model.nv + 1))])
        norms = np.linalg.norm(W, axis=0)
        floor = tol * norms.max()
        basis = np.zeros((W.shape[0], 0))
        kept, residuals = [], np.zeros(W.shape[1])
        for j in range(W.shape[1]):
            if norms[j] <= floor:
                continue
            r = W[:, j] - basis @ (basis.T @ W[:, j])
            r -= basis @ (basis.T @ r)  # re-orthogonalise (classical Gram-Schmidt, twice)
            residuals[j] = np.linalg.norm(r) / norms[j]
            if residuals[j] > tol:
                kept.append(j)
                basis = np.column_stack([basis, r / np.linalg.norm(r)])
        cols = np.array(kept, dtype=int)
        dep = np.setdiff1d(np.arange(W.shape[1]), cols)
        K = np.linalg.lstsq(W[:, cols], W[:, dep], rcond=None)[0]
        K[np.abs(K) < 1e-10] = 0.0
        P = np.zeros((len(cols), W.shape[1]))
        P[np.arange(len(cols)), cols] = 1.0
        P[:, dep] = K
        full = [f"{body}.{p}" for body in self.body_names for p in INERTIAL_PARAMETERS]
        names, expressions = [], []
        for row, c in zip(P, cols):
            others = [(k, full[i]) for i, k in enumerate(row) if k != 0.0 and i != c]
            names.append(full[c] + ("+" if others else ""))
            expressions.append(" ".join([full[c]] + [f"{'+' if k > 0 else '-'} {abs(k):.6g}*{name}"
                                                     for k, name in others]))
        dropped = residuals[dep]
        return BaseParameters(cols, P, tuple(names), tuple(expressions), float(residuals[cols].min()),
                              float(dropped.max()) if dropped.size else 0.0)

    # -- state-order helpers -------------------------------------------------
    def _in(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return x if self._to_pin is None else x[self._to_pin]

    def _out(self, y: np.ndarray) -> np.ndarray:
        return y if self._perm is None else y[self._perm]

    def _out2(self, M: np.ndarray) -> np.ndarray:
        return M if self._perm is None else M[np.ix_(self._perm, self._perm)]

    # -- ArmModel ------------------------------------------------------------
    @property
    def pinocchio_model(self) -> pin.Model:
        """The Pinocchio model (joint order: Pinocchio's; gravity and payload included). Read only."""
        return self._model

    @property
    def base_parameters(self) -> BaseParameters:
        return self._base

    @property
    def tip_frame(self) -> str | None:
        return None if self._tip is None else self._model.frames[self._tip].name

    def position_range(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([lim.lower_rad for lim in self.limits]), np.array([lim.upper_rad for lim in self.limits]))

    def inertia_matrix(self, q: np.ndarray) -> np.ndarray:
        M = pin.crba(self._model, self._data, self._in(q))
        M[self._lower] = M.T[self._lower]
        return self._out2(M)

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return self._out2(pin.computeCoriolisMatrix(self._model, self._data, self._in(q), self._in(qd)))

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        return self._out(pin.computeGeneralizedGravity(self._model, self._data, self._in(q)))

    def potential_energy(self, q: np.ndarray) -> float:
        return float(pin.computePotentialEnergy(self._model, self._data, self._in(q)))

    def acceleration(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q'' by the articulated-body algorithm, after friction."""
        qd = np.asarray(qd, dtype=float)
        tau = np.asarray(tau, dtype=float) - self.viscous * qd - self.coulomb * np.tanh(qd / self.coulomb_velocity_rad_s)
        return self._out(pin.aba(self._model, self._data, self._in(q), self._in(qd), self._in(tau)))

    def rk4_stepper(self):
        """RK4 with :meth:`acceleration` (friction in floats, then ``pin.aba`` on this instance's
        model and work area) and the state in plain floats. Coulomb friction takes numpy's
        tanh, as :meth:`acceleration` does (libm's differs in the last bit)."""
        model, data, aba, array, np_tanh = self._model, self._data, pin.aba, np.array, np.tanh
        v, b, c = self.coulomb_velocity_rad_s, self.viscous.tolist(), self.coulomb.tolist()
        coulomb = any(c)  # without it, tau - D q' - 0 tanh(.) is tau - D q' exactly
        to_pin = None if self._to_pin is None else self._to_pin.tolist()
        perm = None if self._perm is None else self._perm.tolist()

        def aba_cfg(q, w, u):  # q'' [config order] from arrays of q' and lists of q and tau after friction
            if to_pin is None:
                return aba(model, data, array(q), w, array(u)).tolist()
            a = aba(model, data, array([q[i] for i in to_pin]), w[to_pin], array([u[i] for i in to_pin])).tolist()
            return [a[i] for i in perm]

        def stage(t, q, qd, torques):  # q'' at a later stage, the torques evaluated there
            w = array(qd)
            if coulomb:
                return aba_cfg(q, w, [f(t, x, y) - bb * y - cc * z for f, x, y, bb, cc, z
                                      in zip(torques, q, qd, b, c, np_tanh(w / v).tolist())])
            return aba_cfg(q, w, [f(t, x, y) - bb * y for f, x, y, bb in zip(torques, q, qd, b)])

        def step(t, h, q, qd, torques):
            hh = 0.5 * h
            tau = [f(t, x, y) for f, x, y in zip(torques, q, qd)]
            w = array(qd)
            if coulomb:
                u = [y - bb * x - cc * z for y, x, bb, cc, z in zip(tau, qd, b, c, np_tanh(w / v).tolist())]
            else:
                u = [y - bb * x for y, x, bb in zip(tau, qd, b)]
            a1 = aba_cfg(q, w, u)
            tm = t + hh
            v2 = [y + hh * a for y, a in zip(qd, a1)]
            a2 = stage(tm, [x + hh * y for x, y in zip(q, qd)], v2, torques)
            v3 = [y + hh * a for y, a in zip(qd, a2)]
            a3 = stage(tm, [x + hh * y for x, y in zip(q, v2)], v3, torques)
            v4 = [y + h * a for y, a in zip(qd, a3)]
            a4 = stage(t + h, [x + h * y for x, y in zip(q, v3)], v4, torques)
            k = h / 6.0
            return ([x + k * (k1 + 2.0 * (k2 + k3) + k4) for x, k1, k2, k3, k4 in zip(q, qd, v2, v3, v4)],
                    [x + k * (k1 + 2.0 * (k2 + k3) + k4) for x, k1, k2, k3, k4 in zip(qd, a1, a2, a3, a4)], tau)
        return step

    def with_tip_mass(self, mass: float) -> UrdfArm:
        """A copy with a point mass [kg] rigidly attached at the tip frame (same base-parameter columns)."""
        if self._tip is None:
            raise ValueError(f"{self.source}: no tip frame to attach a payload to "
                             f"(none of {', '.join(DEFAULT_TIP_FRAMES)}): pass tip_frame")
        model = pin.Model(self._model)
        frame = model.frames[self._tip]
        j = frame.parentJoint
        model.inertias[j] = model.inertias[j] + frame.placement.act(
            pin.Inertia(float(mass), np.zeros(3), np.zeros((3, 3))))
        arm = copy.copy(self)
        arm._set_model(model)
        arm._update_parameters()
        arm.payload_kg = self.payload_kg + float(mass)
        return arm

    def parameter_names(self, friction: bool = False) -> list[str]:
        """Base parameters "<link>.<m|mx|my|mz|Ixx|Ixy|Iyy|Ixz|Iyz|Izz>" (a trailing "+": combined
        with dependent ones, see :meth:`base_parameter_expressions`), then "D.<joint>" with friction."""
        return list(self._base.names) + ([f"D.{name}" for name in self.joint_names] if friction else [])

    def base_parameter_expressions(self) -> list[str]:
        """Each base parameter as a combination of the full inertial parameters."""
        return list(self._base.expressions)

    def parameters(self, friction: bool = False) -> np.ndarray:
        return np.concatenate([self._a, self.viscous]) if friction else self._a.copy()

    def physical_parameters(self) -> PhysicalParameters:
        """a from each body's log-Cholesky parameters (Rucker and Wensing 2022, Pinocchio's
        ``LogCholeskyParameters``): every value is a body with positive mass and a positive
        definite pseudo-inertia, so the inertias are physically consistent (triangle
        inequalities included). x0: every body 1 kg, its inertia Pinocchio's for zeros."""
        bodies = self.body_names
        names = [f"{body}.eta{k}" for body in bodies for k in range(10)]
        P = self._base.projection

        def each(x: np.ndarray):
            return [pin.LogCholeskyParameters(eta) for eta in x.reshape(len(bodies), 10)]

        def base(x: np.ndarray) -> np.ndarray:
            return P @ np.concatenate([lc.toDynamicParameters() for lc in each(x)])

        def jacobian(x: np.ndarray) -> np.ndarray:
            blocks = [lc.calculateJacobian() for lc in each(x)]
            return np.hstack([P[:, 10 * k:10 * k + 10] @ J for k, J in enumerate(blocks)])

        def describe(x: np.ndarray) -> dict[str, float]:
            out = {}
            for body, lc in zip(bodies, each(x)):
                inertia = lc.toInertia()
                out[f"{body}.mass"] = float(inertia.mass)
                out |= {f"{body}.com_{axis}": float(c) for axis, c in zip("xyz", inertia.lever)}
                out |= {f"{body}.I{axis}{axis}": float(v) for axis, v in zip("xyz", np.diag(inertia.inertia))}
            return out

        n = len(names)
        return PhysicalParameters(names, np.zeros(n), np.full(n, -np.inf), np.full(n, np.inf), base, jacobian,
                                  describe)

    def full_parameters(self) -> np.ndarray:
        """pi: the 10 inertial parameters of every body, in Pinocchio's joint order."""
        return self._pi.copy()

    def regressor(self, q, qd, qr_d, qr_dd, friction: bool = False) -> np.ndarray:
        model, data = self._model, self._data
        q, x, y, a = self._in(q), self._in(qd), self._in(qr_d), self._in(qr_dd)
        Y = pin.computeJointTorqueRegressor(model, data, q, 0.5 * (x + y), a)  # H a + B(x+y)/4 + g
        Y -= pin.computeJointTorqueRegressor(self._model0, self._data0, q, 0.5 * (x - y), self._zero)  # B(x-y)/4
        if friction:
            return np.concatenate([Y.ravel(), self._zero1, qr_d]).take(self._flat_friction).reshape(self.n, -1)
        return Y.ravel().take(self._flat).reshape(self.n, -1)

    def gravity_regressor(self, q: np.ndarray) -> np.ndarray:
        zero = self._zero
        Y = pin.computeJointTorqueRegressor(self._model, self._data, self._in(q), zero, zero)
        return Y.ravel().take(self._flat).reshape(self.n, -1)

    def link_frames(self, q: np.ndarray) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        """Each moving body of the URDF in its parent's (Pinocchio's joint placements; the
        URDF's root is ``"base"``), then the tip frame, if any, in its body's."""
        model, data = self._model, self._data
        pin.forwardKinematics(model, data, self._in(q))
        names = ["base"] + [self._body_name(model, j) for j in range(1, model.njoints)]
        out = [(names[model.parents[j]], names[j], data.liMi[j].translation.copy(),
                pin.Quaternion(data.liMi[j].rotation).coeffs().copy()) for j in range(1, model.njoints)]
        if self._tip is not None:
            frame = model.frames[self._tip]
            if frame.name not in names:
                out.append((names[frame.parentJoint], frame.name, frame.placement.translation.copy(),
                            pin.Quaternion(frame.placement.rotation).coeffs().copy()))
        return out

    # -- task space: the tip frame's world position, axes ``task_axes`` -------
    def _need_task(self) -> None:
        if not self.task_dims:
            raise NotImplementedError(f"{self.source}: this UrdfArm has no task axes (task_axes=...)")

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        self._need_task()
        pin.forwardKinematics(self._model, self._data, self._in(q))
        return pin.updateFramePlacement(self._model, self._data, self._tip).translation[self._axes]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        self._need_task()
        J = pin.computeFrameJacobian(self._model, self._data, self._in(q), self._tip, _LWA)[self._axes]
        return J if self._perm is None else J[:, self._perm]

    def jacobian_dot(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self._need_task()
        pin.computeJointJacobiansTimeVariation(self._model, self._data, self._in(q), self._in(qd))
        dJ = pin.getFrameJacobianTimeVariation(self._model, self._data, self._tip, _LWA)[self._axes]
        return dJ if self._perm is None else dJ[:, self._perm]
