"""Damiao DM-series drivers in MIT mode (DM4310, DM4340, DM8009, ...).

Commands, the three special frames and the field scaling are MIT mode's
(:mod:`firmware_bridge.protocols.mit`); the reply differs. It arrives on the
driver's master ID (MST_ID, configured separately from its CAN ID) as::

    status 4 | id 4 | p 16 | v 12 | t 12 | T_mos 8 | T_rotor 8

where id is the low nibble of the driver's CAN ID and status is 0 (disabled),
1 (enabled) or a fault: 8 over-voltage, 9 under-voltage, A over-current,
B MOS over-temperature, C rotor over-temperature, D communication lost, E overload.
"""
from __future__ import annotations

import can

from firmware_bridge.protocols.base import Feedback
from firmware_bridge.protocols.mit import MitDriver, MitLimits, float_to_uint, uint_to_float

DM_FAULTS = {0x8: "over-voltage", 0x9: "under-voltage", 0xA: "over-current", 0xB: "MOS over-temperature",
             0xC: "rotor over-temperature", 0xD: "communication lost", 0xE: "overload"}


def pack_dm_reply(can_id: int, status: int, fb: Feedback, lim: MitLimits, rotor_temp_c: float) -> bytes:
    p = float_to_uint(fb.position_rad, -lim.p_max, lim.p_max, 16)
    v = float_to_uint(fb.velocity_rad_s, -lim.v_max, lim.v_max, 12)
    t = float_to_uint(fb.torque_nm, -lim.t_max, lim.t_max, 12)
    clamp = lambda c: int(min(max(c, 0.0), 255.0))  # noqa: E731
    return bytes(((status & 0xF) << 4 | (can_id & 0xF), p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8),
                  t & 0xFF, clamp(fb.temperature_c or 0.0), clamp(rotor_temp_c)))


def unpack_dm_reply(data: bytes, lim: MitLimits) -> tuple[int, Feedback] | None:
    """(id nibble, feedback with error_code = status nibble), or None unless 8 bytes."""
    if len(data) != 8:
        return None
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return data[0] & 0xF, Feedback(uint_to_float(p, -lim.p_max, lim.p_max, 16),
                                   uint_to_float(v, -lim.v_max, lim.v_max, 12),
                                   uint_to_float(t, -lim.t_max, lim.t_max, 12), float(data[6]), data[0] >> 4)


class DamiaoDriver(MitDriver):
    def parse(self, msg: can.Message) -> Feedback | None:
        if msg.arbitration_id != self.master_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        decoded = unpack_dm_reply(msg.data, self.limits)
        if decoded is None or decoded[0] != self.can_id & 0xF:
            return None
        return decoded[1]

    def fault(self, fb: Feedback) -> str | None:
        name = DM_FAULTS.get(fb.error_code)
        if name is None and fb.error_code not in (0, 1):
            name = "unknown status"
        return None if name is None else f"{name} (Damiao status 0x{fb.error_code:X})"
