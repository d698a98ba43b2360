"""Design of the decoupling transformations and observer gains (chapter 2), checked."""

from jaxftc.design.types import Design

__all__ = ["Design"]
