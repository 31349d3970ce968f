"""Rigid-body arm models, one module per model, discovered from a registry.

Shared by the runtime (hil: the controllers' nominal model) and the simulator
(sim_plant: the plant it integrates); it imports neither. ``arm_model.urdf``
(any arm from its URDF) needs Pinocchio, the ``[urdf]`` extra, and is not
imported here: import it where a URDF arm is wanted.
"""
from arm_model.base import ArmModel, Link
from arm_model.one_link import OneLink
from arm_model.two_link import TwoLink

MODELS: dict[str, type[ArmModel]] = {"one_link": OneLink, "two_link": TwoLink}


def register_model(name: str, cls: type[ArmModel]) -> None:
    """Make ``[plant] model = name`` build arms of class ``cls``."""
    MODELS[name] = cls


__all__ = ["ArmModel", "Link", "MODELS", "register_model"]
