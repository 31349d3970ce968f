"""Computed-torque control: the model-based law the adaptive laws are measured against.

    q~   = q - q_d
    tau  = H(q) (q_d'' - K_D q~' - K_P q~) + C(q, q') q' + g(q)

With an exact model the closed loop is q~'' + K_D q~' + K_P q~ = 0 on every joint
(critically damped for K_D = 2 sqrt(K_P)); a wrong model leaves the error the
Slotine-Li law learns away. The model is the configured arm's (``ctx.model``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.controllers import Controller, ControllerContext
from hil.signals import ControlOutput, JointState, Reference
from hil.table import Table


@dataclass(frozen=True)
class ComputedTorqueParams:
    K_P: np.ndarray  # 1/s², per joint
    K_D: np.ndarray  # 1/s, per joint


class ComputedTorque(Controller):
    internals = ("v",)  # the commanded acceleration, rad/s²

    @classmethod
    def parse(cls, t: Table, ctx: ControllerContext) -> ComputedTorqueParams:
        return ComputedTorqueParams(t.per_joint("kp", ctx.n, min=0.0, strict_min=True),
                                    t.per_joint("kd", ctx.n, min=0.0, strict_min=True))

    def __init__(self, params: ComputedTorqueParams, ctx: ControllerContext):
        self.p, self.model = params, ctx.model

    def update(self, state: JointState, ref: Reference) -> ControlOutput:
        q, qd, m = state.q, state.qd, self.model
        v = ref.qdd_d - self.p.K_D * (qd - ref.qd_d) - self.p.K_P * (q - ref.q_d)
        tau = m.inertia_matrix(q).dot(v) + m.coriolis_matrix(q, qd).dot(qd) + m.gravity_torque(q)
        return ControlOutput(tau, {"v": v})
