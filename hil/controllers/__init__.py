"""Controllers, one module per law, discovered from a registry.

A user adds a law by subclassing :class:`Controller` and calling
:func:`register_controller` before the config is loaded, or, from an installed
package, as a ``hil.controllers`` entry point (:mod:`hil.plugins`).
"""
from hil.controllers.adaptive_force import AdaptiveForce
from hil.controllers.adaptive_hybrid import AdaptiveHybrid
from hil.controllers.base import Controller, ControllerContext
from hil.controllers.pd import PD
from hil.controllers.mrac import MRAC
from hil.controllers.operational_space import OperationalSpace
from hil.controllers.pid import PID
from hil.controllers.pid_mrac import PIDMRAC
from hil.controllers.slotine_li import SlotineLi

CONTROLLERS: dict[str, type[Controller]] = {
    "pd": PD, "pid": PID, "slotine_li": SlotineLi, "mrac": MRAC, "pid_mrac": PIDMRAC,
    "operational_space": OperationalSpace, "adaptive_force": AdaptiveForce, "adaptive_hybrid": AdaptiveHybrid,
}


def register_controller(kind: str, cls: type[Controller]) -> None:
    """Make ``[controller] kind = kind`` build controllers of class ``cls``."""
    CONTROLLERS[kind] = cls


__all__ = ["CONTROLLERS", "Controller", "ControllerContext", "register_controller"]
