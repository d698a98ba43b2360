"""jaxftc: fault detection, isolation, estimation and fault-tolerant control of Euler-Lagrange
systems, as pure JAX functions (jit, vmap, scan, grad)."""

from jaxftc import runtime as _runtime

# Double precision (the exo-state z grows as the integral of the outputs), one host device per
# usable core and the persistent compilation cache, set before JAX starts (jaxftc.runtime).
try:
    _runtime.configure()
except ValueError as _e:  # a bad environment variable: named, and the defaults used
    import warnings as _warnings

    _warnings.warn(f"{_e}; using the defaults with the compile cache off (the command line "
                   "refuses it)", stacklevel=2)
    _runtime.configure(cpu_devices="auto", compile_cache=False, vector_width_env="auto")

__version__ = "0.1.0"


#: names served on first use from their modules, so that ``import jaxftc`` (and ``jaxftc
#: list``) does not import JAX: the linearization, and the vectorisable sine and cosine
#: (:mod:`jaxftc.trig`) for users' plants
_LAZY = {"linearize": "jaxftc.linearization", "linearize_loop": "jaxftc.linearization",
         "to_control": "jaxftc.linearization", "sin": "jaxftc.trig", "cos": "jaxftc.trig",
         "sincos": "jaxftc.trig"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'jaxftc' has no attribute {name!r}")
