"""Host side of one motor driver: turns commands into frames and frames into feedback."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import can


@dataclass(frozen=True, slots=True)
class Feedback:
    """One decoded reply: joint position [rad], velocity [rad/s], measured torque [N·m]."""

    position_rad: float
    velocity_rad_s: float
    torque_nm: float
    temperature_c: float | None = None
    error_code: int = 0


class MotorDriver(ABC):
    """Codec for one driver on a bus; builds frames and parses replies, does no I/O.

    Methods never raise on a malformed frame: :meth:`parse` returns ``None`` for
    any frame that is not a well-formed reply from this driver.
    """

    #: arbitration IDs this driver's replies arrive on (used to route frames)
    reply_ids: frozenset[int]
    #: data lengths of the frames one tick puts on the bus for this driver (command, reply)
    frames_per_tick: tuple[int, ...]

    @abstractmethod
    def enable(self) -> list[can.Message]:
        """Frames that put the driver in torque-control mode."""

    @abstractmethod
    def disable(self) -> list[can.Message]:
        """Frames that take the driver out of torque-control mode (torque off)."""

    @abstractmethod
    def set_zero(self) -> list[can.Message]:
        """Frames that make the present position the driver's zero."""

    @abstractmethod
    def command(self, torque_nm: float) -> can.Message:
        """One torque command frame; the torque is clamped to the driver's range."""

    @abstractmethod
    def parse(self, msg: can.Message) -> Feedback | None:
        """Decode ``msg`` if it is a well-formed reply from this driver, else ``None``."""

    def fault(self, fb: Feedback) -> str | None:
        """What the fault this reply reports is, or None if the driver reports none."""
        return None
