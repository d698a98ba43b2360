"""Euler-Lagrange plants, and the built-in plant kinds a scenario names (``plant.kind``).

A plant kind is a factory ``factory(**params) -> ELPlant`` registered in
:data:`jaxftc.registry.PLANTS`; a scenario's ``[plant]`` table (minus ``kind``) is its keyword
arguments. The built-ins are ``"auv"`` (:func:`auv`) and ``"two_link_arm"``
(:func:`arm`); your own come from a plugin file or an entry point (``docs/own_system.md``)::

    from jaxftc.plants import register

    @register("vessel")
    def make_vessel(mass: float = 30.0, ...) -> ELPlant: ...
"""

import numpy as np

from jaxftc.plants.auv import AUV
from jaxftc.plants.base import ELPlant
from jaxftc.plants.lagrangian import LagrangianPlant
from jaxftc.plants.manipulator import (
    TwoLinkParams,
    two_link_arm,
    two_link_closed_form,
    two_link_params,
)
from jaxftc.registry import PLANTS

#: ``@register("name")``: register a plant factory as kind ``name`` (:data:`PLANTS`)
register = PLANTS.register


def _mat3(v, what: str) -> np.ndarray:
    """Scalar -> s I; list of 3 -> diag; 3 x 3 -> matrix (the AUV's matrix parameters)."""
    from jaxftc.errors import ScenarioError

    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(3)
    if a.shape == (3,):
        return np.diag(a)
    if a.shape == (3, 3):
        return a
    raise ScenarioError(f"{what} must be a scalar, a diagonal of length 3 or a 3x3 matrix, got "
                        f"shape {a.shape}")


@register("auv")
def auv(coriolis_m22: float = 80.041, Jm=0.0, B=0.0, MV=None, NV=None) -> AUV:
    """The thesis' AUV (:meth:`AUV.thesis`, reference §1.1); ``Jm``, ``B``, ``MV``, ``NV``: a
    scalar (times I), a diagonal of 3 or a 3x3 matrix (None: the thesis' value)."""
    return AUV.thesis(coriolis_m22=float(coriolis_m22), Jm=_mat3(Jm, "plant.Jm"),
                      B=_mat3(B, "plant.B"),
                      MV=None if MV is None else _mat3(MV, "plant.MV"),
                      NV=None if NV is None else _mat3(NV, "plant.NV"))


@register("two_link_arm")
def arm(m1: float = 1.0, m2: float = 1.0, l1: float = 1.0, l2: float = 1.0, lc1: float = 0.5,
        lc2: float = 0.5, I1: float | None = None, I2: float | None = None, g: float = 9.81,
        damping: float = 0.0) -> LagrangianPlant:
    """The planar two-link arm (:func:`two_link_arm`); SI units, I1/I2 None: uniform rods."""
    kw = {"m1": m1, "m2": m2, "l1": l1, "l2": l2, "lc1": lc1, "lc2": lc2, "I1": I1, "I2": I2,
          "g": g, "damping": damping}
    return two_link_arm(**{k: float(v) for k, v in kw.items() if v is not None})


__all__ = [
    "AUV",
    "ELPlant",
    "LagrangianPlant",
    "TwoLinkParams",
    "arm",
    "auv",
    "register",
    "two_link_arm",
    "two_link_closed_form",
    "two_link_params",
]
