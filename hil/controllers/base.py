"""Controller contract: a pure computation, state and reference in, torque out.

A controller does no I/O and reads no clock; it may keep internal state
(integrators, parameter estimates) advanced by exactly ``ctx.dt_s`` per call.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.signals import ControlOutput, JointState, Reference
from hil.table import Table


@dataclass(frozen=True)
class ControllerContext:
    n: int  # joints
    dt_s: float  # loop period
    torque_limit_nm: np.ndarray  # per joint, as the safety layer enforces it
    model: Any = None  # the nominal arm model (sim_plant.dynamics.ArmModel)
    force_sensors: int = 0  # force sensors configured; JointState.force_n holds 3 values per sensor
    payload_kg: float = 0.0  # the payload the config attaches at the tip ([plant.payload] mass; 0: none)


class Controller(ABC):
    #: names of the internals update() returns (logged on /controller; numbers or arrays)
    internals: tuple[str, ...] = ()
    #: the space of the reference it tracks: "joint" or "task" (must match the trajectory's)
    space = "joint"

    @classmethod
    @abstractmethod
    def parse(cls, t: Table, ctx: ControllerContext) -> Any:
        """Validate this controller's keys of ``[controller]``; return its parameters.

        Raise ``t.error(key, problem)`` for a bad value (it names the key path)."""

    @abstractmethod
    def __init__(self, params: Any, ctx: ControllerContext):
        ...

    @abstractmethod
    def update(self, state: JointState, ref: Reference) -> ControlOutput:
        """Torque [N·m] for this tick. Called once per tick, in order."""

    def notify(self, kind: str) -> None:
        """An event of the world (e.g. ``payload_attach``) was logged since the last tick."""
