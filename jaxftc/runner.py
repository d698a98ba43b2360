"""Batched runs of the closed loop: the old import path of :func:`jaxftc.simulate.run_batch`
(now in :mod:`jaxftc.simulate.batch`, with its compile cache in
:mod:`jaxftc.simulate.compiled`)."""

from __future__ import annotations

from jaxftc.simulate.batch import (  # noqa: F401
    COMPILED,
    _jits,
    _pick_chunk,
    _vadv,
    _vfin,
    _vinit,
    run_batch,
    to_numpy,
)

__all__ = ["run_batch", "to_numpy"]
