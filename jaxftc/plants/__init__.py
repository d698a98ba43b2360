"""Euler-Lagrange plants."""

from jaxftc.plants.auv import AUV
from jaxftc.plants.base import ELPlant

__all__ = ["AUV", "ELPlant"]
