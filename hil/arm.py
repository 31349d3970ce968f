"""Joint feedback and commands over the driver buses, as the loop sees them."""
from __future__ import annotations

import numpy as np

from firmware_bridge.joint_bus import JointBus
from hil.clock import Clock
from hil.signals import JointState


class DriverTimeout(Exception):
    """Some joints did not answer, or answered with a fault; ``str()`` names them."""


class ArmIO:
    """Feedback frames -> :class:`JointState`; torques -> command frames.

    A joint that has not answered since the last read keeps its last known state
    and its ``age_ticks`` grows; the loop decides what that means.
    """

    def __init__(self, joint_bus: JointBus, names: list[str]):
        self.bus = joint_bus
        self.names = names
        n = len(names)
        self.q, self.qd, self.tau = np.zeros(n), np.zeros(n), np.zeros(n)
        self.age = np.zeros(n, dtype=np.int64)
        self.answered = np.zeros(n, dtype=bool)
        self.force = np.zeros(3 * len(joint_bus.sensors))
        self.faults: list[str] = []  # faults reported in the latest poll
        self.joint_faults: dict[int, str] = {}  # each joint's latest reply's fault, kept across polls

    def _take(self, replies) -> None:
        self.age += 1
        n = len(self.names)
        self.faults = []
        for i, fb in enumerate(replies[:n]):
            if fb is not None:
                if (fault := self.bus.drivers[i].fault(fb)) is not None:
                    self.faults.append(f"driver fault on joint {self.names[i]}: {fault}")
                    self.joint_faults[i] = self.faults[-1]
                else:
                    self.joint_faults.pop(i, None)
                self.q[i], self.qd[i], self.tau[i] = fb.position_rad, fb.velocity_rad_s, fb.torque_nm
                self.age[i] = 0
                self.answered[i] = True
        for j, reading in enumerate(replies[n:]):
            if reading is not None:
                self.force[3 * j:3 * j + 3] = reading.force_n

    def enable(self, clock: Clock, timeout_s: float = 0.5) -> None:
        """Put every driver in torque mode and wait until each has answered.

        Raises :class:`DriverTimeout` naming the silent or faulted joints; then
        no torque has been commanded.
        """
        self.bus.enable()
        self.bus.request_sensors()
        waited = 0.0
        while True:
            clock.settle(0.002)
            self._take(self.bus.poll())
            if self.answered.all():
                if self.joint_faults:
                    raise DriverTimeout(f"refusing to start: {'; '.join(self.joint_faults.values())}")
                self.age[:] = -1  # the enable replies are tick 0's feedback: age 0 at the first read
                return
            waited += 0.002
            if waited >= timeout_s:
                silent = [n for n, ok in zip(self.names, self.answered) if not ok]
                raise DriverTimeout(f"no answer within {timeout_s:g} s from joint(s) {', '.join(silent)}")

    def read(self) -> JointState:
        self._take(self.bus.poll())
        return JointState(self.q.copy(), self.qd.copy(), self.tau.copy(), self.age.copy(), self.force.copy(),
                          tuple(self.faults))

    def write(self, tau_nm: np.ndarray) -> None:
        """Send the torques, then ask the sensors for the next tick's readings."""
        self.bus.command(tau_nm)
        self.bus.request_sensors()

    def stop(self) -> None:
        """Zero torque, then out of motor mode, on every driver; one driver's send
        failing (bus-off, full queue) does not keep the others from stopping."""
        errors = []
        for d in self.bus.drivers:
            for msg in (d.command(0.0), *d.disable()):
                try:
                    self.bus.bus.send(msg)
                except Exception as e:  # keep stopping the others
                    errors.append(e)
        if errors:
            raise errors[0]
