"""Euler-Lagrange plants."""

from jaxftc.plants.auv import AUV
from jaxftc.plants.base import ELPlant
from jaxftc.plants.lagrangian import LagrangianPlant
from jaxftc.plants.manipulator import (
    TwoLinkParams,
    two_link_arm,
    two_link_closed_form,
    two_link_params,
)

__all__ = [
    "AUV",
    "ELPlant",
    "LagrangianPlant",
    "TwoLinkParams",
    "two_link_arm",
    "two_link_closed_form",
    "two_link_params",
]
