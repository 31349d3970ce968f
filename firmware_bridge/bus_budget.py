"""How much of a classical CAN bus a configuration uses.

A standard-ID data frame with n data bytes is 47 + 8 n bits on the wire
(start of frame, 11-bit ID, control, data, CRC, ACK, end of frame and the
3-bit intermission); bit stuffing adds at most floor((34 + 8 n - 1) / 4) bits
(the 34 stuffable bits before the data plus the data). An 8-byte frame is thus
111 bits, 135 at worst. A configuration whose worst case exceeds
``MAX_LOAD`` of the bitrate is refused: arbitration delays grow without bound
as a bus approaches saturation, and error frames need room.
"""
from __future__ import annotations

from dataclasses import dataclass

MAX_LOAD = 0.8


def frame_bits(dlc: int, worst_case: bool = True) -> int:
    """Bits on the wire of one classical standard-ID data frame with ``dlc`` bytes."""
    bits = 47 + 8 * dlc
    return bits + (34 + 8 * dlc - 1) // 4 if worst_case else bits


@dataclass(frozen=True)
class BusLoad:
    bits_per_tick: int  # worst case
    nominal_bits_per_tick: int
    rate_hz: float
    bitrate: int

    @property
    def load(self) -> float:
        """Worst-case fraction of the bitrate used."""
        return self.bits_per_tick * self.rate_hz / self.bitrate

    @property
    def nominal_load(self) -> float:
        return self.nominal_bits_per_tick * self.rate_hz / self.bitrate

    @property
    def max_rate_hz(self) -> float:
        """The highest loop rate that stays within MAX_LOAD."""
        return MAX_LOAD * self.bitrate / self.bits_per_tick


def bus_load(frames_dlc: list[int], rate_hz: float, bitrate: int) -> BusLoad:
    """Load of a bus carrying frames of these lengths once per tick."""
    return BusLoad(sum(frame_bits(d) for d in frames_dlc), sum(frame_bits(d, False) for d in frames_dlc),
                   rate_hz, bitrate)
