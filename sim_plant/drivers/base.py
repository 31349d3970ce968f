"""Contract of a simulated motor driver: the device side of one joint on the bus."""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

import can


def no_torque(t: float, q: float, qd: float) -> float:
    """A driver's torque while it applies none (disabled, faulted, timed out)."""
    return 0.0


def constant_torque(tau: float) -> Callable[[float, float, float], float]:
    """A driver's torque while it applies ``tau`` whatever the joint does."""
    return lambda t, q, qd: tau


class SimDriver(ABC):
    """Answers frames as the real driver would and produces the joint torque.

    ``t`` is plant time [s]; ``q``, ``qd`` are the joint's position [rad] and
    velocity [rad/s]. Nothing here blocks or raises on a malformed frame.
    """

    #: arbitration IDs of the frames this driver listens to
    listen_ids: frozenset[int]

    @classmethod
    @abstractmethod
    def from_params(cls, can_id: int, params, command_timeout_s: float) -> "SimDriver":
        """The simulated driver for a joint configured with the host protocol's ``params``;
        it drops torque when no command arrives for ``command_timeout_s`` (0: never)."""

    @abstractmethod
    def receive(self, msg: can.Message, t: float, q: float, qd: float) -> bool:
        """Take one frame addressed to this driver; True if the driver answers it."""

    @abstractmethod
    def torque(self, t: float, q: float, qd: float) -> float:
        """Torque [N·m] the driver applies to its joint at this instant."""

    def torque_function(self, t0: float, t1: float) -> Callable[[float, float, float], float]:
        """The integrator's twin of :meth:`torque` for plant times in [t0, t1] during which the
        driver receives nothing: f(t, q, qd) equal to ``torque(t, q, qd)`` there, with the same
        effects on the driver. Drivers return a cheaper function where their law is fixed over
        the interval (no timeout falls in it); the default is :meth:`torque` itself."""
        return self.torque

    @abstractmethod
    def reply(self, q: float, qd: float, torque_nm: float) -> can.Message:
        """The reply frame reporting this state."""

    def fail(self, code: int = 0) -> None:
        """Enter the driver's own fault state (``code``: its error code, 0 its generic
        one): it drops torque and reports the fault as the real driver does."""
        raise NotImplementedError(f"{type(self).__name__} has no fault state to inject")

    def next_cyclic_s(self) -> float:
        """Plant time [s] of the next frame the driver sends on its own (inf: none)."""
        return float("inf")

    def cyclic(self, t: float, q: float, qd: float, torque_nm: float) -> list[can.Message]:
        """Frames due at plant time ``t`` that the driver sends unasked (an ODrive's
        encoder estimates and heartbeat), reporting this state."""
        return []
