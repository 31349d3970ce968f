"""Simulated sensor nodes on the bus."""
from __future__ import annotations

from abc import ABC, abstractmethod

import can
import numpy as np

from firmware_bridge.protocols.force_sensor import pack_reading


class SimSensor(ABC):
    listen_ids: frozenset[int]

    @abstractmethod
    def receive(self, msg: can.Message) -> bool:
        """True if ``msg`` asks for a reading."""

    @abstractmethod
    def reply(self, force_n: np.ndarray) -> can.Message:
        """The reply frame for this measurement."""


class SimForceSensor(SimSensor):
    """Answers every zero-length request with one reading (see firmware_bridge.protocols.force_sensor)."""

    def __init__(self, can_id: int, reply_id: int, counts_per_n: float = 100.0):
        self.can_id, self.reply_id, self.counts_per_n = can_id, reply_id, counts_per_n
        self.listen_ids = frozenset({can_id})
        self.sequence = 0

    def receive(self, msg: can.Message) -> bool:
        return len(msg.data) == 0

    def reply(self, force_n: np.ndarray) -> can.Message:
        data = pack_reading(force_n, self.counts_per_n, self.sequence)
        self.sequence = (self.sequence + 1) & 0xFF
        return can.Message(arbitration_id=self.reply_id, data=data, is_extended_id=False)
