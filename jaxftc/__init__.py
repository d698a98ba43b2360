"""jaxftc: fault detection, isolation, estimation and fault-tolerant control of Euler-Lagrange
systems, as pure JAX functions (jit, vmap, scan, grad)."""

from jaxftc import runtime as _runtime

# Double precision (the exo-state z grows as the integral of the outputs), one host device per
# usable core and the persistent compilation cache, set before JAX starts (jaxftc.runtime).
_runtime.configure()

__version__ = "0.1.0"

#: the vectorisable sine and cosine (:mod:`jaxftc.trig`), for users' plants; imported on first
#: use so that ``import jaxftc`` (and ``jaxftc list``) does not import JAX
_LAZY = {"sin": "jaxftc.trig", "cos": "jaxftc.trig", "sincos": "jaxftc.trig"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'jaxftc' has no attribute {name!r}")
