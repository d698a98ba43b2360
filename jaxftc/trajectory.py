"""Reference trajectories as data: ``xd_i(t) = offset_i + slope_i t + amp_i cos(freq_i t + phase_i)``.

The thesis' zig-zag [3.58] is ``[9 cos(t/9), t/3, pi/6]``; the large-disturbance study of
chapter 4 uses ``[9 cos t, t/3, 1]``. Each field is an (m,) array, so trajectories vmap.
"""

from __future__ import annotations

import numpy as np
from jax import Array

from jaxftc import trig
from jaxftc._pytree import host_leaf, pytree_dataclass


@pytree_dataclass
class Trajectory:
    """Per-coordinate line plus one cosine; every field (m,), units of the coordinate
    (``slope`` per s, ``freq`` in rad/s, ``phase`` in rad)."""

    offset: Array
    slope: Array
    amp: Array
    freq: Array
    phase: Array

    def __call__(self, t: Array) -> tuple[Array, Array, Array]:
        """``(xd, xd', xd'')`` at time ``t`` (s), each (m,)."""
        arg = self.freq * t + self.phase
        s, c = trig.sincos(arg)
        xd = self.offset + self.slope * t + self.amp * c
        xd_d = self.slope - self.amp * self.freq * s
        xd_dd = -self.amp * self.freq**2 * c
        return xd, xd_d, xd_dd

    def sv(self, t: Array) -> tuple[tuple, tuple, tuple]:
        """:meth:`__call__` as tuples of m scalars (the closed loop's form)."""
        from jaxftc.sv import times

        def lin(a, b):  # a + b, skipping known zeros
            return a if b is None else (b if times(a, 1.0) is None else a + b)

        xd, xd_d, xd_dd = [], [], []
        for i in range(self.offset.shape[-1]):
            amp, w, slope = self.amp[i], self.freq[i], self.slope[i]
            line = lin(self.offset[i], times(slope, t))
            if times(amp, 1.0) is None:  # no cosine term (known at trace time)
                zero = 0.0 * t
                xd.append(line + zero)
                xd_d.append(slope + zero)
                xd_dd.append(zero)
                continue
            arg = lin(self.phase[i], times(w, t))
            s, c = trig.sincos(arg)
            xd.append(line + amp * c)
            xd_d.append(slope - amp * w * s)
            xd_dd.append(-amp * w * w * c)
        return tuple(xd), tuple(xd_d), tuple(xd_dd)


def trajectory(offset=0.0, slope=0.0, amp=0.0, freq=0.0, phase=0.0, *, m: int) -> Trajectory:
    """Build a :class:`Trajectory`; scalars broadcast to (m,)."""

    def vec(v, name):
        a = np.broadcast_to(np.asarray(v, dtype=float), (m,)) if np.ndim(v) == 0 else np.asarray(
            v, dtype=float
        )
        if a.shape != (m,):
            raise ValueError(f"trajectory '{name}' must be a scalar or a list of length m = {m}, "
                             f"got shape {a.shape}")
        return host_leaf(a)

    return Trajectory(vec(offset, "offset"), vec(slope, "slope"), vec(amp, "amp"),
                      vec(freq, "freq"), vec(phase, "phase"))


def zigzag() -> Trajectory:
    """The thesis' zig-zag manoeuvre [3.58]: ``[9 cos(t/9), t/3, pi/6]``."""
    return trajectory(offset=[0, 0, np.pi / 6], slope=[0, 1 / 3, 0], amp=[9, 0, 0],
                      freq=[1 / 9, 0, 0], m=3)
