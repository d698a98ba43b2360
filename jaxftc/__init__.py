"""jaxftc: fault detection, isolation, estimation and fault-tolerant control of Euler-Lagrange
systems, as pure JAX functions (jit, vmap, scan, grad)."""

import jax

# Double precision by default: the exo-state z grows as the integral of the outputs.
jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
