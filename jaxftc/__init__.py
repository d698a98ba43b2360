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
