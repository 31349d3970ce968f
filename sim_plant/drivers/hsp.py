"""A joint of a simulated HSP serial board (:mod:`sim_plant.hsp_board` speaks for it)."""
from __future__ import annotations

from sim_plant.drivers.base import SimDriver, constant_torque


class SimHspJoint(SimDriver):
    """One joint of a simulated board: applies what the board set (no frames of its own)."""

    listen_ids = frozenset()

    def __init__(self, t_max: float):
        self.t_max = t_max
        self.enabled = False
        self.fault = 0
        self.torque_nm = 0.0
        self.zero_offset_rad = 0.0

    @classmethod
    def from_params(cls, can_id: int, params, command_timeout_s: float) -> "SimHspJoint":
        return cls(params.t_max)

    def receive(self, msg, t: float, q: float, qd: float) -> bool:
        return False

    def torque(self, t: float, q: float, qd: float) -> float:
        return self.torque_nm if self.enabled else 0.0

    def torque_function(self, t0: float, t1: float):
        return constant_torque(self.torque(t0, 0.0, 0.0))  # only the board changes it, between steps

    def reply(self, q: float, qd: float, torque_nm: float):
        raise NotImplementedError("an HSP joint answers through its board")

    def fail(self, code: int = 0) -> None:
        self.disable(code or 6)  # driver error

    def disable(self, fault: int = 0) -> None:
        self.enabled, self.torque_nm = False, 0.0
        self.fault = fault or self.fault
