"""Fault signals as data [thesis 3.59-3.62, reference §1.3].

A scenario's faults are one :class:`Faults` pytree of arrays with a leading fault axis ``K``,
so thousands of fault draws (onsets, sizes, channels) vmap without code branches: every kind
is a number in ``kind`` and is evaluated with ``jnp.where``.

Kinds (``profile`` of the fault level ``l(t)`` for ``t >= onset``, 0 before):

- ``step``: ``l = magnitude`` (a bias).
- ``ramp_hold``: ``l = magnitude * clip((t - onset) / duration, 0, 1)`` (``duration = 0``: step).
- ``drift``: ``l = magnitude * (t - onset)`` (``magnitude`` in units per second).
- ``intermittent``: ``l = magnitude`` while ``(t - onset) mod period < duty * period``.
- ``loss_of_effectiveness``: the channel loses the fraction ``k = magnitude * ramp`` of its
  signal: an actuator applies ``(1 - k) tau_i``, a sensor reads ``(1 - k)`` of its component.
- ``stuck``: from ``onset`` the channel is stuck at ``magnitude`` (actuator force, or the
  sensor's reading along its direction).

Additive kinds on actuators add ``l(t) e_channel`` to ``tau`` (so the thesis' ``fa``); on
sensors they add ``l(t) Ds[:, channel]`` (``fs`` of the thesis) or ``l(t) direction`` to ``y``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxftc import fault_specs, sv
from jaxftc._pytree import host_leaf, pytree_dataclass

KINDS: tuple[str, ...] = (
    "step",
    "ramp_hold",
    "loss_of_effectiveness",
    "stuck",
    "drift",
    "intermittent",
)
TARGETS: tuple[str, ...] = ("actuator", "sensor")
_ADDITIVE = (0, 1, 4, 5)  # kind codes that add to the signal
_FAULT_KEYS = ("kind", "target", "channel", "direction", "onset", "magnitude", "duration",
               "period", "duty")


@pytree_dataclass
class Faults:
    """``K`` fault signals. All fields are arrays with leading axis ``K``.

    Attributes:
        kind: (K,) int, index into :data:`KINDS`.
        act_dir: (K, m) actuator channel selector (``e_channel``; zero rows for sensor faults).
        sens_dir: (K, n) output direction (``Ds[:, channel]`` or a user ``direction``).
        fs_col: (K, p) which column of ``Ds`` the fault drives (one-hot; zero for faults along
            an explicit direction or on actuators), so the true ``fs`` can be reported.
        onset: (K,) s.  magnitude: (K,) units of the channel.  duration: (K,) s.
        period: (K,) s (intermittent).  duty: (K,) fraction in (0, 1] (intermittent).
    """

    kind: Array
    act_dir: Array
    sens_dir: Array
    fs_col: Array
    onset: Array
    magnitude: Array
    duration: Array
    period: Array
    duty: Array

    @property
    def count(self) -> int:
        return int(self.kind.shape[-1])


def _profile_k(f: Faults, k: int, t: Array) -> tuple[Array, Array, Array]:
    """(level, active, ramp) of fault ``k`` at time ``t``; scalars."""
    onset, dur, per, mag, kind = f.onset[k], f.duration[k], f.period[k], f.magnitude[k], \
        f.kind[k]
    active = t >= onset
    dt_on = jnp.maximum(t - onset, 0.0)
    safe_dur = jnp.where(dur > 0, dur, 1.0)
    ramp = jnp.where(dur > 0, jnp.clip(dt_on / safe_dur, 0.0, 1.0), 1.0) * active
    safe_per = jnp.where(per > 0, per, 1.0)
    on_phase = jnp.where(per > 0, jnp.mod(dt_on, safe_per) < f.duty[k] * safe_per, True)
    level = jnp.select(
        [kind == 0, kind == 1, kind == 4, kind == 5],
        [mag * active, mag * ramp, mag * dt_on * active, mag * (active & on_phase)],
        0.0,
    )
    return level, active.astype(level.dtype), ramp


def _actuators(f: Faults, t: Array, tau: tuple) -> tuple:
    """Force the actuators deliver (m scalars) given the commanded ``tau`` (m scalars)."""
    m = len(tau)
    add = [0.0] * m
    loe = [0.0] * m
    mask = [0.0] * m
    val = [0.0] * m
    for k in range(f.count):
        level, active, ramp = _profile_k(f, k, t)
        kind, mag = f.kind[k], f.magnitude[k]
        lo = jnp.where(kind == 2, mag * ramp, 0.0)
        st = jnp.where(kind == 3, active, 0.0)
        sval = jnp.where(kind == 3, mag * active, 0.0)
        for i in range(m):
            d = f.act_dir[k, i]
            if sv.times(d, 1.0) is None:  # channel not driven by this fault (known zero)
                continue
            add[i] = sv.fma(add[i], level, d)
            loe[i] = sv.fma(loe[i], lo, d)
            mask[i] = sv.fma(mask[i], st, d)
            val[i] = sv.fma(val[i], sval, d)
    if not f.count:
        return tuple(tau)
    return tuple((1.0 - jnp.clip(mask[i], 0.0, 1.0)) * ((1.0 - loe[i]) * tau[i] + add[i])
                 + val[i] for i in range(m))


def _sensors(f: Faults, t: Array, y_clean: tuple) -> tuple:
    """Faulty measurement (n scalars) from the fault-free ``y_clean = C_out x`` (n scalars)."""
    y = list(y_clean)
    n = len(y)
    for k in range(f.count):
        level, active, ramp = _profile_k(f, k, t)
        kind, mag = f.kind[k], f.magnitude[k]
        d = [f.sens_dir[k, i] for i in range(n)]
        dd = sv.dot(d, d)
        dd = jnp.where(dd > 0, dd, 1.0)
        comp = sv.dot(d, y_clean) / dd  # the clean reading along the direction
        lo = jnp.where(kind == 2, mag * ramp, 0.0)
        st = jnp.where(kind == 3, active, 0.0)
        coef = level - lo * comp + st * (mag - comp)
        y = [sv.fma(y[i], coef, d[i]) for i in range(n)]  # y + coef d, known zeros skipped
    return tuple(y)


def _sensor_value(f: Faults, t: Array, p: int) -> tuple:
    """The true ``fs`` (p scalars) along the columns of ``Ds`` (additive kinds)."""
    out = [jnp.zeros((), dtype=jnp.result_type(t, float))] * p
    for k in range(f.count):
        level, _, _ = _profile_k(f, k, t)
        out = [sv.fma(out[j], level, f.fs_col[k, j]) for j in range(p)]
    return tuple(out)


def _like(x, out: tuple):
    """``out`` in the form of ``x``: a :class:`jaxftc.sv.Vec` for vectors, else an array."""
    return sv.Vec(out) if sv.is_small(x) else sv.arr(out)


# One API for arrays and the closed loop's vectors: array in, array out; a tuple of scalars or
# a Vec in, a Vec out (the ``*_sv`` names are the vector forms' names before).
def actuator_faults(f: Faults, t: Array, tau):
    """Force the actuators deliver, (m,), given the commanded ``tau`` (m,) at time ``t``."""
    return _like(tau, _actuators(f, t, sv.vec(tau)))


def sensor_faults(f: Faults, t: Array, y_clean):
    """Faulty measurement (n,) from the fault-free one ``y_clean = C_out x`` (n,) at ``t``."""
    return _like(y_clean, _sensors(f, t, sv.vec(y_clean)))


def sensor_fault_value(f: Faults, t: Array, p: int | None = None):
    """The true ``fs`` (p,) along the columns of ``Ds`` (additive kinds) at time ``t``: an
    array, or a Vec when ``p`` (the number of columns) is given (the closed loop's form)."""
    if p is None:
        return sv.arr(_sensor_value(f, t, f.fs_col.shape[-1]))
    return sv.Vec(_sensor_value(f, t, p))


def actuator_faults_sv(f: Faults, t: Array, tau) -> sv.Vec:
    """:func:`actuator_faults` on vectors."""
    return sv.Vec(_actuators(f, t, sv.vec(tau)))


def sensor_faults_sv(f: Faults, t: Array, y_clean) -> sv.Vec:
    """:func:`sensor_faults` on vectors."""
    return sv.Vec(_sensors(f, t, sv.vec(y_clean)))


def sensor_fault_value_sv(f: Faults, t: Array, p: int) -> sv.Vec:
    """:func:`sensor_fault_value` as a Vec of ``p`` scalars."""
    return sv.Vec(_sensor_value(f, t, p))


def apply_actuator_faults(f: Faults, t: Array, tau: Array) -> Array:
    """Force the actuators deliver, (m,), given the commanded ``tau`` (m,): an array."""
    return sv.arr(_actuators(f, t, sv.vec(tau)))


def apply_sensor_faults(f: Faults, t: Array, y_clean: Array) -> Array:
    """Faulty measurement (n,) from ``y_clean = C_out x`` (n,): an array."""
    return sv.arr(_sensors(f, t, sv.vec(y_clean)))


def no_faults(m: int, n: int, p: int) -> Faults:
    """An empty fault set (K = 0)."""
    return build_faults([], m=m, Ds=np.zeros((n, p)))


def build_faults(specs: Sequence[Mapping[str, Any]], *, m: int, Ds: Any) -> Faults:
    """Build :class:`Faults` from scenario tables (see the module docstring).

    Each spec is a mapping with ``kind``, ``target`` (``actuator``|``sensor``), ``channel``
    (actuator index, or ``Ds`` column for sensors) or ``direction`` (sensor output vector of
    length n), ``onset`` (s), ``magnitude``, ``duration`` (s, default 0), ``period`` (s),
    ``duty`` (default 0.5).
    """
    Ds = np.asarray(Ds, dtype=float)
    if Ds.ndim == 1:
        Ds = Ds[:, None]
    n, p = Ds.shape
    rows: dict[str, list] = {k: [] for k in ("kind", "act_dir", "sens_dir", "fs_col", "onset",
                                             "magnitude", "duration", "period", "duty")}
    for i, s in enumerate(specs):
        unknown = set(s) - set(_FAULT_KEYS)
        if unknown:
            raise ValueError(
                f"fault {i}: unknown key(s) {sorted(unknown)}; valid keys are {list(_FAULT_KEYS)}"
            )
        kind = s.get("kind")
        if kind not in KINDS:
            raise ValueError(f"fault {i}: unknown kind {kind!r}; valid kinds are {list(KINDS)}")
        target = s.get("target", "actuator")
        if target not in TARGETS:
            raise ValueError(
                f"fault {i}: unknown target {target!r}; valid targets are {list(TARGETS)}"
            )
        f = fault_specs.parse(s, m)  # the defaults and the channel index, in one reader
        act = np.zeros(m)
        sens = np.zeros(n)
        col = np.zeros(p)
        if target == "actuator":
            if "direction" in s:
                raise ValueError(f"fault {i}: 'direction' is for sensor faults; use 'channel'")
            ch = f.channel
            if not 0 <= ch < m:
                raise ValueError(f"fault {i}: actuator channel {ch} out of range 0..{m - 1}")
            act[ch] = 1.0
        else:
            if "direction" in s:
                sens = np.asarray(s["direction"], dtype=float)
                if sens.shape != (n,):
                    raise ValueError(
                        f"fault {i}: sensor 'direction' must have length n = {n}, "
                        f"got shape {sens.shape}"
                    )
            else:
                ch = f.channel - m
                if not 0 <= ch < p:
                    raise ValueError(
                        f"fault {i}: sensor channel {ch} is not a column of Ds (0..{p - 1}); "
                        "give 'direction' for a fault outside Ds"
                    )
                sens = Ds[:, ch].copy()
                col[ch] = 1.0
        duration = f.duration
        if duration < 0:
            raise ValueError(f"fault {i}: duration must be >= 0, got {duration}")
        rows["kind"].append(KINDS.index(kind))
        rows["act_dir"].append(act)
        rows["sens_dir"].append(sens)
        rows["fs_col"].append(col)
        rows["onset"].append(f.onset)
        rows["magnitude"].append(f.magnitude)
        rows["duration"].append(duration)
        rows["period"].append(f.period)
        rows["duty"].append(f.duty)
    K = len(specs)
    return Faults(
        kind=host_leaf(np.array(rows["kind"], dtype=np.int32).reshape(K)),
        act_dir=host_leaf(np.array(rows["act_dir"]).reshape(K, m)),
        sens_dir=host_leaf(np.array(rows["sens_dir"]).reshape(K, n)),
        fs_col=host_leaf(np.array(rows["fs_col"]).reshape(K, p)),
        onset=host_leaf(np.array(rows["onset"]).reshape(K)),
        magnitude=host_leaf(np.array(rows["magnitude"]).reshape(K)),
        duration=host_leaf(np.array(rows["duration"]).reshape(K)),
        period=host_leaf(np.array(rows["period"]).reshape(K)),
        duty=host_leaf(np.array(rows["duty"]).reshape(K)),
    )
