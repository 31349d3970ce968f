"""Rigid-body arm models, one module per model, discovered from a registry."""
from sim_plant.dynamics.base import ArmModel, Link
from sim_plant.dynamics.one_link import OneLink
from sim_plant.dynamics.two_link import TwoLink

MODELS: dict[str, type[ArmModel]] = {"one_link": OneLink, "two_link": TwoLink}


def register_model(name: str, cls: type[ArmModel]) -> None:
    """Make ``[plant] model = name`` build arms of class ``cls``."""
    MODELS[name] = cls


__all__ = ["ArmModel", "Link", "MODELS", "register_model"]
