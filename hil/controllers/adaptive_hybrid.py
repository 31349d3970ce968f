"""Adaptive hybrid motion/force control: sliding along a surface while pressing on it.

The paper stops at "combining the adaptive motion control and force control"
(section 2.6); this is that combination, built from its two laws. With n the
surface normal (into it), t the tangent and s = (x - origin) . t the tip's
position along the surface, the reference is [s_d(t), f_d(t)]:

* along t, the operational-space adaptive law (eq. 21-31) with
  x_r' = t (s_d' - lambda s~) + n (x' . n), x_r'' = t (s_d'' - lambda s~'), so that
  S = x' - x_r' = t (s~' + lambda s~) is purely tangential:
  tau_t = Y(q, q', q_r', q_r'') a_hat - J^T K_D S,  a_hat' = -P Y^T J^-1 S;
* along n, the adaptive force law (eq. 32-41, :mod:`hil.controllers.adaptive_force`)
  gives f, applied as tau_n = J^T n f.

tau = tau_t + tau_n. The tangential law compensates the arm's full dynamics with
the normal velocity as its reference, so the force loop sees the 1-D surface
model the force law assumes. Near a singular configuration it holds as the
operational-space law does (no force is then commanded).

Stale feedback: both updates (a_hat' = -P Y^T J^-1 S and m_hat' = -P y S) couple
every joint, so on a tick where any joint's reading is stale both are held and
``frozen`` = 1.0 is logged; the torque is still computed from the last known state.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.controllers.adaptive_force import ForceLaw, ForceLawParams, needs_planar_force_sensor, normal_mass, \
    unit_normal
from hil.controllers.base import ControllerContext
from hil.controllers.operational_space import OperationalSpace, OperationalSpaceParams
from hil.signals import ControlOutput, JointState, Reference
from hil.table import Table


@dataclass(frozen=True)
class AdaptiveHybridParams:
    motion: OperationalSpaceParams
    force: ForceLawParams
    normal: np.ndarray
    origin_m: np.ndarray


class AdaptiveHybrid(OperationalSpace):
    internals = ("tracked", "x_m", "S", "a_hat", "m_hat", "V_motion", "V_force", "det_J", "holding", "frozen")
    space = "hybrid"

    @classmethod
    def parse(cls, t: Table, ctx: ControllerContext) -> AdaptiveHybridParams:
        needs_planar_force_sensor(t, ctx, "adaptive_hybrid")
        return AdaptiveHybridParams(
            OperationalSpace.parse(t, ctx), ForceLaw.parse(t, prefix="force_"), unit_normal(t),
            t.per_joint("origin_m", 2, each="task axis",
                        doc="where s = 0 on the surface, s = (x − origin) · t the tracked position"))

    def __init__(self, params: AdaptiveHybridParams, ctx: ControllerContext):
        super().__init__(params.motion, ctx)
        self.hp = params
        self.force_law = ForceLaw(params.force, ctx.dt_s)
        self.n = params.normal
        self.t = np.array([-self.n[1], self.n[0]])

    def task_references(self, state: JointState, ref: Reference, x: np.ndarray, x_dot: np.ndarray):
        lam, n, t = self.p.lam[0], self.n, self.t
        s_tilde = float((x - self.hp.origin_m) @ t) - ref.q_d[0]
        s_tilde_dot = float(x_dot @ t) - ref.qd_d[0]
        x_r_dot = t * (ref.qd_d[0] - lam * s_tilde) + n * float(x_dot @ n)
        x_r_ddot = t * (ref.qdd_d[0] - lam * s_tilde_dot)
        return t * (s_tilde_dot + lam * s_tilde), x_r_dot, x_r_ddot, np.array([s_tilde])

    def update(self, state: JointState, ref: Reference) -> ControlOutput:
        q, qd, model, n = state.q, state.qd, self.model, self.n
        J = model.jacobian(q)
        det_J = self.det(J)
        x, x_dot = model.tip_position(q), J @ qd
        S_x, x_r_dot, x_r_ddot, s_tilde = self.task_references(state, ref, x, x_dot)
        events = self._singularity_guard(q, det_J, s_tilde)
        f_e = float(state.force_n[:2] @ n)
        V_force = 0.0
        m_hat = self.force_law.m_hat  # logged as used this tick (before its step), as a_hat is
        frozen = self.stale.any(state)
        if self.holding:
            tau, S_x, S_q, a_hat = self._hold(q, qd, J)
        else:
            tau, S_q, a_hat = self._track(q, qd, J, S_x, x_r_dot, x_r_ddot, frozen)
            f, _, m_hat, V_force = self.force_law.update(f_e, self.hp.force.k_e * float(x_dot @ n), ref.q_d[1],
                                                     ref.qd_d[1], ref.qdd_d[1], normal_mass(model, q, J, n), frozen)
            tau = tau + J.T @ (f * n)
        a_tilde = a_hat - self.a
        V_motion = 0.5 * S_q @ model.inertia_matrix(q) @ S_q + 0.5 * a_tilde @ (self.P_inv * a_tilde)
        s = float((x - self.hp.origin_m) @ self.t)
        return ControlOutput(tau, {"tracked": np.array([s, f_e]), "x_m": x, "S": S_x, "a_hat": a_hat,
                                   "m_hat": m_hat, "V_motion": float(V_motion),
                                   "V_force": float(V_force), "det_J": det_J,
                                   "holding": float(self.holding), "frozen": float(frozen)}, events)
