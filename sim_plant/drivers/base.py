"""Contract of a simulated motor driver: the device side of one joint on the bus."""
from __future__ import annotations

from abc import ABC, abstractmethod

import can


class SimDriver(ABC):
    """Answers frames as the real driver would and produces the joint torque.

    ``t`` is plant time [s]; ``q``, ``qd`` are the joint's position [rad] and
    velocity [rad/s]. Nothing here blocks or raises on a malformed frame.
    """

    #: arbitration IDs of the frames this driver listens to
    listen_ids: frozenset[int]

    @abstractmethod
    def receive(self, msg: can.Message, t: float, q: float, qd: float) -> bool:
        """Take one frame addressed to this driver; True if the driver answers it."""

    @abstractmethod
    def torque(self, t: float, q: float, qd: float) -> float:
        """Torque [N·m] the driver applies to its joint at this instant."""

    @abstractmethod
    def reply(self, q: float, qd: float, torque_nm: float) -> can.Message:
        """The reply frame reporting this state."""
