"""Simulated ODrive axis on CANSimple (firmware 0.6 behaviour, torque control).

It takes the host's commands without answering them, applies
``Input_Torque * gear_ratio`` at the joint (clamped to ``t_max``) only in
CLOSED_LOOP_CONTROL with TORQUE_CONTROL selected, and sends encoder estimates
and torques every ``feedback_period_ms`` and a heartbeat every 100 ms on its
own. Its watchdog (``command_timeout_s``, 0 disables it) disarms the axis with
WATCHDOG_TIMER_EXPIRED when Set_Input_Torque stops arriving in closed loop,
as ``axis.config.enable_watchdog`` does on the real one.
"""
from __future__ import annotations

import math
import struct

import can

from firmware_bridge.protocols.odrive import (
    CLEAR_ERRORS, CLOSED_LOOP_CONTROL, ENCODER_ESTIMATES, ESTOP, HEARTBEAT, IDLE, SET_ABSOLUTE_POSITION,
    SET_AXIS_STATE, SET_CONTROLLER_MODE, SET_INPUT_TORQUE, SET_INPUT_VEL, TORQUE_CONTROL, TORQUES,
    VELOCITY_CONTROL, ODriveParams,
    arbitration_id, pack_floats, pack_heartbeat,
)
from sim_plant.drivers.base import SimDriver, constant_torque, no_torque

WATCHDOG_TIMER_EXPIRED, ESTOP_REQUESTED = 0x1000000, 0x2000000
VEL_GAIN_NM_PER_TURN_S = 0.16  # the ODrive's default controller.config.vel_gain (at the motor)
HEARTBEAT_PERIOD_S = 0.1


class SimODriveDriver(SimDriver):
    def __init__(self, node_id: int, params: ODriveParams, command_timeout_s: float = 0.1):
        self.node_id = node_id
        self.params = params
        self.command_timeout_s = command_timeout_s
        self.listen_ids = frozenset(arbitration_id(node_id, c) for c in (
            ESTOP, SET_AXIS_STATE, SET_CONTROLLER_MODE, SET_INPUT_VEL, SET_INPUT_TORQUE, CLEAR_ERRORS,
            SET_ABSOLUTE_POSITION))
        self.input_vel_turn_s = 0.0
        self.axis_state = IDLE
        self.axis_error = 0  # set it to inject a fault: the axis disarms
        self.control_mode = 0
        self.input_torque_nm = 0.0  # at the motor
        self.last_command_t = -math.inf
        self.zero_offset_rad = 0.0
        self._period_s = params.feedback_period_ms * 1e-3
        self._next_feedback_s = 0.0
        self._next_heartbeat_s = 0.0

    @classmethod
    def from_params(cls, can_id: int, params: ODriveParams, command_timeout_s: float) -> "SimODriveDriver":
        return cls(can_id, params, command_timeout_s)

    def _frame(self, cmd_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=arbitration_id(self.node_id, cmd_id), data=data, is_extended_id=False)

    def receive(self, msg: can.Message, t: float, q: float, qd: float) -> bool:
        if (msg.arbitration_id not in self.listen_ids or msg.is_extended_id or msg.is_error_frame
                or msg.is_remote_frame):
            return False  # not a frame for this axis
        cmd, data = msg.arbitration_id & 0x1F, bytes(msg.data)
        if cmd == ESTOP:
            self.axis_error |= ESTOP_REQUESTED
            self.axis_state = IDLE
        elif cmd == CLEAR_ERRORS:
            self.axis_error = 0
        elif cmd == SET_AXIS_STATE and len(data) == 8:  # CANSimple commands are DLC 8 (the DBC)
            state = struct.unpack_from("<I", data)[0]
            if state == IDLE or (state == CLOSED_LOOP_CONTROL and not self.axis_error):
                self.axis_state = state
                self.input_torque_nm, self.last_command_t = 0.0, t
        elif cmd == SET_CONTROLLER_MODE and len(data) >= 8:
            self.control_mode = struct.unpack_from("<I", data)[0]
        elif cmd == SET_INPUT_TORQUE and len(data) == 8:
            tau = struct.unpack_from("<f", data)[0]
            if math.isfinite(tau):  # a NaN/Inf torque is dropped: it neither moves the torque nor feeds the watchdog
                self.input_torque_nm, self.last_command_t = tau, t
        elif cmd == SET_INPUT_VEL and len(data) == 8:
            vel = struct.unpack_from("<f", data)[0]
            if math.isfinite(vel):
                self.input_vel_turn_s, self.last_command_t = vel, t
        elif cmd == SET_ABSOLUTE_POSITION and len(data) == 8:
            pos = struct.unpack_from("<f", data)[0]
            if math.isfinite(pos):
                self.zero_offset_rad = q - 2.0 * math.pi * pos / self.params.gear_ratio
        else:
            return False
        return False  # the ODrive never answers a command

    def fail(self, code: int = 0) -> None:
        self.axis_error |= code or 0x20  # DRV_FAULT

    def torque(self, t: float, q: float, qd: float) -> float:
        if self.axis_state != CLOSED_LOOP_CONTROL or self.control_mode not in (TORQUE_CONTROL, VELOCITY_CONTROL):
            return 0.0
        if self.command_timeout_s > 0.0 and t - self.last_command_t > self.command_timeout_s:
            self.axis_error |= WATCHDOG_TIMER_EXPIRED
            self.axis_state = IDLE
            return 0.0
        if self.axis_error:
            self.axis_state = IDLE
            return 0.0
        n = self.params.gear_ratio
        if self.control_mode == VELOCITY_CONTROL:  # the ODrive's velocity loop, at the motor
            tau = VEL_GAIN_NM_PER_TURN_S * (self.input_vel_turn_s - qd * n / (2.0 * math.pi)) * n
        else:
            tau = self.input_torque_nm * n
        return min(max(tau, -self.params.t_max), self.params.t_max)

    def torque_function(self, t0: float, t1: float):
        if self.axis_state != CLOSED_LOOP_CONTROL or self.control_mode not in (TORQUE_CONTROL, VELOCITY_CONTROL):
            return no_torque
        if (self.axis_error or self.control_mode != TORQUE_CONTROL
                or (self.command_timeout_s > 0.0 and t1 - self.last_command_t > self.command_timeout_s)):
            return self.torque  # it disarms on the way (as torque() does), or follows the velocity
        return constant_torque(self.torque(t0, 0.0, 0.0))  # torque control: Input_Torque alone

    def reply(self, q: float, qd: float, torque_nm: float) -> can.Message:
        """The encoder estimates (the ODrive has no reply to a command; :meth:`cyclic` sends this)."""
        n = self.params.gear_ratio
        return self._frame(ENCODER_ESTIMATES, pack_floats((q - self.zero_offset_rad) * n / (2.0 * math.pi),
                                                          qd * n / (2.0 * math.pi)))

    def next_cyclic_s(self) -> float:
        return min(self._next_feedback_s, self._next_heartbeat_s)

    def cyclic(self, t: float, q: float, qd: float, torque_nm: float) -> list[can.Message]:
        out = []
        if self._next_heartbeat_s <= t + 1e-9:
            out.append(self._frame(HEARTBEAT, pack_heartbeat(self.axis_error, self.axis_state)))
            self._next_heartbeat_s += HEARTBEAT_PERIOD_S
        if self._next_feedback_s <= t + 1e-9:
            n = self.params.gear_ratio
            out.append(self._frame(TORQUES, pack_floats(self.input_torque_nm, torque_nm / n)))
            out.append(self.reply(q, qd, torque_nm))
            self._next_feedback_s += self._period_s
        return out
