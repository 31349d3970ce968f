"""PD control with optional gravity compensation (paper eq. 5-8).

    q~  = q - q_d
    tau = -K_P q~ - K_D q~' [+ g(q)]                                  (eq. 5)

With V = 1/2 q'^T H q' + 1/2 q~^T K_P q~ (eq. 6) and a set-point,
V' = -q'^T (K_D + D) q' <= 0 (eq. 8), so the arm settles on q_d wherever it
starts; without g(q) a vertical arm settles where K_P q~ balances gravity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.controllers.base import Controller, ControllerContext
from hil.signals import ControlOutput, JointState, Reference
from hil.table import Table


@dataclass(frozen=True)
class PDParams:
    K_P: np.ndarray  # N·m/rad
    K_D: np.ndarray  # N·m·s/rad
    gravity_compensation: bool


class PD(Controller):
    internals = ("tau_g",)

    @classmethod
    def parse(cls, t: Table, ctx: ControllerContext) -> PDParams:
        n = ctx.n
        return PDParams(t.per_joint("kp", n, min=0.0, unit="N·m/rad",
                                    doc="K_P: the stiffness on the position error, τ = −K_P q̃ − K_D q̃' (eq. 5)"),
                        t.per_joint("kd", n, min=0.0, unit="N·m·s/rad",
                                    doc="K_D: the damping on the velocity error q̃' = q' − q_d' (eq. 5)"),
                        t.boolean("gravity_compensation", False,
                                  doc="adds the nominal model's gravity torque g(q) to the PD torque (eq. 5)"))

    def __init__(self, params: PDParams, ctx: ControllerContext):
        self.p = params
        self.model = ctx.model if params.gravity_compensation else None
        self._zero = np.zeros(ctx.n)
        self._minus_K_P = -params.K_P  # -K_P q~: the same product, the negation once

    def update(self, state: JointState, ref: Reference) -> ControlOutput:
        q_tilde = state.q - ref.q_d
        q_tilde_dot = state.qd - ref.qd_d
        g = self.model.gravity_torque(state.q) if self.model is not None else self._zero
        tau = self._minus_K_P * q_tilde - self.p.K_D * q_tilde_dot + g  # eq. 5 (+ g)
        return ControlOutput(tau, {"tau_g": g})
