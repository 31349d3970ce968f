"""Operational-space adaptive motion control (paper section 2.5, eq. 21-31).

The end effector's position x [m] tracks x_d(t) with the Slotine-Li law written
in task space:

    x~  = x - x_d,   S = x~' + lambda x~,   x_r' = x_d' - lambda x~         (eq. 23-24)
    F   = y a_hat - K_D S,   tau = J^T F                                    (eq. 26, 21)
    a_hat' = -P y^T S                                                       (eq. 30)
    V   = 1/2 S^T M_x S + 1/2 a~^T P^-1 a~,   V' = -S^T K_D S               (eq. 28, 31)

The task-space model M_x x'' + V_x + G_x = F (eq. 22) has M_x = J^-T H J^-1 and is
linear in the same parameters as the joint-space one, which gives y without
forming M_x (derived; the paper leaves y implicit): with q_r' = J^-1 x_r' and
q_r'' = J^-1 (x_r'' - J' q_r'),

    y = J^-T Y(q, q', q_r', q_r''),   so  tau = Y a_hat - J^T K_D S  and  a_hat' = -P Y^T J^-1 S.

Near a singular configuration J^-1 does not exist. When |det J| drops below
``singularity_margin`` times its largest value over the workspace the law
raises a ``singularity`` event and holds where it is, in joint space:
tau = g_hat(q) - K_hold_p (q - q_hold) - K_hold_d q' (the estimated gravity and a
joint PD about the configuration where the hold began; adaptation frozen). It resumes tracking
only when |det J| is back above twice that margin *and* the reference has come
within ``resume_distance_m`` of the held tip, so an unreachable target is held
off, not chased back into the singularity. No NaN or Inf leaves this module.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.controllers.adaptation import Adaptation, RobustAdaptation
from hil.controllers.base import Controller, ControllerContext
from hil.signals import ControlOutput, JointState, Reference
from hil.table import Table


@dataclass(frozen=True)
class OperationalSpaceParams:
    lam: np.ndarray  # 1/s, per task axis
    K_D: np.ndarray  # N·s/m, per task axis
    P: np.ndarray  # per parameter
    a_hat0: np.ndarray
    singularity_margin: float
    K_hold_p: np.ndarray  # N·m/rad, per joint
    K_hold_d: np.ndarray  # N·m·s/rad, per joint
    resume_distance_m: float
    robust: RobustAdaptation


class OperationalSpace(Controller):
    internals = ("x_m", "x_tilde_m", "S", "a_hat", "V", "det_J", "holding")
    space = "task"

    @classmethod
    def parse(cls, t: Table, ctx: ControllerContext) -> OperationalSpaceParams:
        dims = ctx.model.task_dims
        if dims != ctx.n:
            raise t.error("kind", f"operational_space needs as many task axes as joints "
                                  f"(a square Jacobian); the model has {dims} axes and {ctx.n} joints")
        names = ctx.model.parameter_names()
        each = f"parameter: {', '.join(names)}"
        return OperationalSpaceParams(
            t.per_joint("lambda", dims, min=0.0, strict_min=True, each="task axis"),
            t.per_joint("kd", dims, min=0.0, strict_min=True, each="task axis"),
            t.per_joint("gamma", len(names), min=0.0, strict_min=True, each=each),
            t.per_joint("a_hat0", len(names), 0.0, each=each),
            t.number("singularity_margin", 0.05, min=0.0, max=0.5, strict_min=True),
            t.per_joint("hold_kp", ctx.n, 10.0, min=0.0),
            t.per_joint("hold_kd", ctx.n, 1.0, min=0.0),
            t.number("resume_distance_m", 0.01, min=0.0, strict_min=True),
            RobustAdaptation.parse(t, names))

    def __init__(self, params: OperationalSpaceParams, ctx: ControllerContext):
        self.p = params
        self.dt = ctx.dt_s
        self.model = ctx.model
        self.a = ctx.model.parameters()
        self.adaptation = Adaptation(params.P, params.a_hat0, params.robust, ctx.dt_s)
        self.P_inv = 1.0 / params.P
        # the largest |det J| over the arm's configurations sets the scale of "near singular"
        grid = np.linspace(-np.pi, np.pi, 181)
        det_max = max(abs(np.linalg.det(ctx.model.jacobian(np.r_[0.0, np.full(ctx.n - 1, g)]))) for g in grid)
        self.det_enter = params.singularity_margin * det_max
        self.det_leave = 2.0 * self.det_enter
        self.holding = False
        self.q_hold = None

    def notify(self, kind: str) -> None:
        self.adaptation.notify(kind)

    def update(self, state: JointState, ref: Reference) -> ControlOutput:
        q, qd, model = state.q, state.qd, self.model
        J = model.jacobian(q)
        det_J = float(np.linalg.det(J))
        x = model.tip_position(q)
        S_x, x_r_dot, x_r_ddot, tracking_error = self.task_references(state, ref, x, J @ qd)
        events = self._singularity_guard(q, det_J, tracking_error)
        if self.holding:
            tau, S_x, S_q, a_hat = self._hold(q, qd, J)
        else:
            tau, S_q, a_hat = self._track(q, qd, J, S_x, x_r_dot, x_r_ddot)
        a_tilde = a_hat - self.a
        V = 0.5 * S_q @ model.inertia_matrix(q) @ S_q + 0.5 * a_tilde @ (self.P_inv * a_tilde)  # eq. 28
        return ControlOutput(tau, {"x_m": x, "x_tilde_m": x - ref.q_d, "S": S_x, "a_hat": a_hat, "V": float(V),
                                   "det_J": det_J, "holding": float(self.holding)}, events)

    def task_references(self, state: JointState, ref: Reference, x: np.ndarray, x_dot: np.ndarray):
        """S, x_r', x_r'' and the tracking error (eq. 23-24)."""
        lam = self.p.lam
        x_tilde = x - ref.q_d
        x_tilde_dot = x_dot - ref.qd_d
        return (x_tilde_dot + lam * x_tilde, ref.qd_d - lam * x_tilde, ref.qdd_d - lam * x_tilde_dot, x_tilde)

    def _track(self, q, qd, J, S_x, x_r_dot, x_r_ddot):
        """tau = J^T (y a_hat - K_D S) = Y a_hat - J^T K_D S; a_hat' = -P Y^T J^-1 S (eq. 26, 21, 30)."""
        q_r_dot = np.linalg.solve(J, x_r_dot)
        q_r_ddot = np.linalg.solve(J, x_r_ddot - self.model.jacobian_dot(q, qd) @ q_r_dot)
        Y = self.model.regressor(q, qd, q_r_dot, q_r_ddot)
        a_hat = self.adaptation.a_hat
        tau = Y @ a_hat - J.T @ (self.p.K_D * S_x)
        S_q = np.linalg.solve(J, S_x)  # = q' - q_r'
        self.adaptation.step(Y.T @ S_q)
        return tau, S_q, a_hat

    def _hold(self, q, qd, J):
        """Estimated gravity, Y(q, q', 0, 0) a_hat = g_hat(q), plus a joint PD about q_hold."""
        zero = np.zeros(self.model.n)
        a_hat = self.adaptation.a_hat
        g_hat = self.model.regressor(q, qd, zero, zero) @ a_hat
        tau = g_hat - self.p.K_hold_p * (q - self.q_hold) - self.p.K_hold_d * qd
        return tau, J @ qd, qd, a_hat

    def _singularity_guard(self, q, det_J: float, tracking_error: np.ndarray) -> list[tuple[str, str]]:
        if not self.holding and abs(det_J) < self.det_enter:
            self.holding, self.q_hold = True, q.copy()
            return [("singularity", f"|det J| = {abs(det_J):.3g} m² < {self.det_enter:.3g} m²: holding "
                                    "the joints where they are (estimated gravity and joint PD)")]
        if self.holding and abs(det_J) > self.det_leave and np.linalg.norm(tracking_error) < self.p.resume_distance_m:
            self.holding = False
            return [("singularity_cleared", f"|det J| = {abs(det_J):.3g} m²: tracking again")]
        return []
