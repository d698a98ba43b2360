"""jaxftc: fault detection, isolation, estimation and fault-tolerant control of Euler-Lagrange
systems, as pure JAX functions (jit, vmap, scan, grad)."""

from jaxftc import runtime as _runtime

# Double precision (the exo-state z grows as the integral of the outputs), one host device per
# usable core and the persistent compilation cache, set before JAX starts (jaxftc.runtime).
try:
    _runtime.configure()
except ValueError as _e:  # a bad environment variable: named, and the defaults used
    import warnings as _warnings

    _warnings.warn(f"{_e}; using the defaults (the command line refuses it)", stacklevel=2)
    _runtime.configure(cpu_devices="auto", compile_cache=False)

__version__ = "0.1.0"


#: names served from :mod:`jaxftc.linearization` on first use (JAX stays unimported until then)
_LAZY = {"linearize", "linearize_loop", "to_control"}


def __getattr__(name: str):
    if name in _LAZY:
        from jaxftc import linearization

        return getattr(linearization, name)
    raise AttributeError(f"module 'jaxftc' has no attribute {name!r}")
