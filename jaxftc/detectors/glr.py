"""Willsky-Jones generalised likelihood ratio (GLR) bank on the innovations of the EKF.

Willsky & Jones (1976), "A generalized likelihood ratio approach to the detection and
estimation of jumps in linear systems", IEEE TAC 21(1), 108-112. For a fault of unknown size
``nu`` and known profile starting at sample ``theta``, the innovations of the (linearised)
filter are ``gamma_k = G_k(theta) nu + gamma_k^0`` with ``gamma_k^0 ~ N(0, S_k)`` white, where the
*signature* ``G_k(theta)`` (n_y,) follows from propagating the fault through the plant (true
state effect ``alpha``) and through the filter (estimate effect ``beta``). With
``delta = alpha - beta`` (the error-state effect, W-J eqs. 11-14):

    G_k      = H delta_k + D l_s(k - theta)                     (sensor profile l_s along D)
    delta_k+ = delta_k - K_k G_k                                (measurement update)
    delta_k+1 = F_k delta_k+ + Gu_k b l_a(k - theta + 1/2)     (actuator profile l_a along b)

and the sufficient statistics (W-J eqs. 16-18, scalar nu)

    d_k(theta) = sum_{j=theta..k} G_j^T S_j^-1 gamma_j,   C_k(theta) = sum G_j^T S_j^-1 G_j,

give the unknown-size GLR ``l_k(theta) = d^2 / C`` (with ``nu_hat = d / C``, W-J eq. 19) and
the known-size log-likelihood ratio ``L_k(theta) = nu0 d - nu0^2 C / 2`` (W-J eq. 23). The
bank keeps, for every hypothesis ``h`` and every candidate onset in a sliding window of ``W``
samples (slot ``i`` = onset ``i`` samples ago), ``delta``, ``d`` and ``C`` in the scan carry,
and reports per sample the maximum over the window of both statistics.

Cost: the bank is the detector's hot loop, ``H W`` signatures per realisation and hold. The
measurement step forms only the whitened signature ``L^T G`` (``S^-1 = L L^T``), whose one
two-output reduction gives both ``d`` and ``C``; the gain's correction and the propagation are
one product, ``delta <- F (I - K H) delta - F K D l_s + Gu b l_a`` (in :func:`time_step`), and
the slots move in the same pass. The same sums as the equations above, to rounding (about
1e-12 relative); three times faster than forming ``G``, ``S^-1 G`` and ``delta+`` each as
its own pass over the bank (``docs/detectors.md``, cost).

Sample convention: the measurement ``k`` is taken at ``t_k = k Ts`` (start of hold ``k``); a
candidate onset at ``t_theta``: an actuator fault acts from the start of hold ``theta`` (first
seen at sample ``theta + 1``), a sensor fault ``l_s(age Ts)`` from sample ``theta`` on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import Array  # noqa: E402

from jaxftc._pytree import pytree_dataclass  # noqa: E402

TARGETS = ("actuator", "sensor")
PROFILES = ("step", "ramp_hold")


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """One fault hypothesis of the bank.

    Attributes:
        name: class name (``fa1``, ``fs`` ...). target: ``"actuator"`` or ``"sensor"``.
        channel: actuator channel (0..m-1) or column of ``Ds`` (sensor).
        profile: ``"step"`` or ``"ramp_hold"`` (``l = clip(age / duration, 0, 1)``).
        duration: ramp time (s). magnitude: the known size ``nu0`` of the known-size LLR
            (units of the channel: N, N m, or the sensor's).
    """

    name: str
    target: str
    channel: int
    profile: str = "step"
    duration: float = 0.0
    magnitude: float = 1.0

    def __post_init__(self):
        if self.target not in TARGETS:
            raise ValueError(f"hypothesis {self.name!r}: unknown target {self.target!r}; "
                             f"valid: {list(TARGETS)}")
        if self.profile not in PROFILES:
            raise ValueError(f"hypothesis {self.name!r}: unknown profile {self.profile!r}; "
                             f"valid: {list(PROFILES)}")
        if self.duration < 0 or not np.isfinite(self.duration):
            raise ValueError(f"hypothesis {self.name!r}: duration must be >= 0 s")
        if not np.isfinite(self.magnitude) or self.magnitude == 0:
            raise ValueError(f"hypothesis {self.name!r}: magnitude must be finite and non-zero")

    def level(self, age_s: np.ndarray) -> np.ndarray:
        """Profile ``l(age)`` (dimensionless, 0..1) at ``age_s`` seconds after the onset."""
        a = np.asarray(age_s, dtype=float)
        if self.profile == "step" or self.duration == 0:
            return (a >= 0).astype(float)
        return np.clip(a / self.duration, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class GLRConfig:
    """Static structure of the bank.

    Attributes:
        hypotheses: the fault hypotheses. window: number of candidate onsets (samples; the
            last ``window * Ts`` seconds). Ts: sample time (s). m: actuator channels.
        D: (n, p) sensor-fault directions (``Ds``) as a tuple of rows (hashable).
        ref_age: slot whose ``C`` is reported as ``C_ref`` (the signature energy of an onset
            ``ref_age * stride`` samples ago, for ``d' = |nu0| sqrt(C_ref)``); -1: the oldest.
        stride: samples between candidate onsets (1: hold resolution); the window covers
            ``window * stride`` samples.
    """

    hypotheses: tuple[Hypothesis, ...]
    window: int
    Ts: float
    m: int
    D: tuple[tuple[float, ...], ...]
    ref_age: int = -1
    stride: int = 1

    def __post_init__(self):
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1 sample, got {self.stride}")
        if not self.hypotheses:
            raise ValueError("the GLR bank needs at least one hypothesis")
        if self.window < 1:
            raise ValueError(f"window must be >= 1 sample, got {self.window}")
        names = [h.name for h in self.hypotheses]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate hypothesis names {names}")
        p = len(self.D[0]) if self.D else 0
        for h in self.hypotheses:
            lim = self.m if h.target == "actuator" else p
            if not 0 <= h.channel < lim:
                raise ValueError(f"hypothesis {h.name!r}: channel {h.channel} out of range "
                                 f"[0, {lim}) for target {h.target!r}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(h.name for h in self.hypotheses)

    def arrays(self) -> dict[str, np.ndarray]:
        """``act`` (H, m), ``sens`` (H, n) directions; ``l_meas`` (H, W) sensor level at
        age ``i Ts``; ``l_act`` (H, W) actuator level over the hold after age ``i`` (at
        ``(i + 1/2) Ts``); ``nu0`` (H,) known sizes."""
        D = np.asarray(self.D, dtype=float)
        n = D.shape[0]
        Hn = len(self.hypotheses)
        act, sens = np.zeros((Hn, self.m)), np.zeros((Hn, n))
        lm, la = np.zeros((Hn, self.window)), np.zeros((Hn, self.window))
        age = np.arange(self.window) * self.Ts
        for i, h in enumerate(self.hypotheses):
            if h.target == "actuator":
                act[i, h.channel] = 1.0
                la[i] = h.level(age + 0.5 * self.Ts)
            else:
                sens[i] = D[:, h.channel]
                lm[i] = h.level(age)
        nu0 = np.array([h.magnitude for h in self.hypotheses])
        return {"act": act, "sens": sens, "l_meas": lm, "l_act": la, "nu0": nu0}


@pytree_dataclass
class BankState:
    """Carry of the bank (one realisation).

    Attributes: delta (H, W, ns) error-state signature per hypothesis and candidate onset,
    the prior at the next sample (after :func:`time_step`, slots already moved for it; the
    same after :func:`measurement_step`, whose correction the next time step applies); d, C
    (H, W) the W-J sums; k () int, samples accumulated;
    n () int, samples seen; phase () int, samples since the newest slot's onset.
    """

    delta: Array
    d: Array
    C: Array
    k: Array
    n: Array
    phase: Array


def init_state(cfg: GLRConfig, ns: int, dtype=jnp.float64) -> BankState:
    """Empty bank: no candidate onsets yet."""
    Hn, W = len(cfg.hypotheses), cfg.window
    z = jnp.zeros((), jnp.int32)
    return BankState(jnp.zeros((Hn, W, ns), dtype), jnp.zeros((Hn, W), dtype),
                     jnp.zeros((Hn, W), dtype), z, z, z)


def levels(cfg: GLRConfig, age: Array, target: str) -> Array:
    """Profiles (H, W) at the slots' ages ``age`` (W,) in samples for the hypotheses on
    ``target`` (zero rows for the others)."""
    rows = []
    for h in cfg.hypotheses:
        a = age * cfg.Ts
        if h.target != target:
            rows.append(jnp.zeros_like(a))
        elif h.profile == "step" or h.duration == 0:
            rows.append((a >= 0).astype(a.dtype))
        else:
            rows.append(jnp.clip(a / h.duration, 0.0, 1.0))
    return jnp.stack(rows)


def _shift(a: Array) -> Array:
    """Slot i -> i + 1 along axis 1 (the oldest onset leaves), a fresh zero slot 0."""
    return jnp.concatenate([jnp.zeros_like(a[:, :1]), a[:, :-1]], axis=1)


def _is_new(cfg: GLRConfig, n_seen: Array) -> Array:
    """Whether the sample with index ``n_seen`` opens a new candidate onset."""
    return (n_seen % cfg.stride) == 0


def _meas_levels(cfg: GLRConfig, phase: Array) -> Array:
    """Sensor profiles ``l_s`` (H, W) at the slots' ages ``i stride + phase`` (samples)."""
    if cfg.stride == 1:
        return jnp.asarray(cfg.arrays()["l_meas"])
    return levels(cfg, jnp.arange(cfg.window) * cfg.stride + phase, "sensor")


def measurement_step(cfg: GLRConfig, st: BankState, innov: Array, Sinv: Array, K: Array,
                     H: Array, active: Array, sample: Array | None = None
                     ) -> tuple[BankState, dict]:
    """Sample ``k``: a new candidate onset (every ``cfg.stride`` samples), signatures, W-J
    sums and statistics.

    ``st.delta`` stays the prior signature at this sample: the filter's correction
    ``delta+ = delta - K G`` is applied with the next :func:`time_step` (which takes the same
    ``K``), in one pass with the propagation; :func:`posterior` gives ``delta+`` of one slot.

    Args:
        innov: (n,) innovation. Sinv: (n, n) inverse innovation covariance (symmetric
            positive definite). K: (ns, n) gain (zero when the filter did not update; unused
            here, kept for the call's symmetry with :func:`time_step`). H: (n, ns) output
            matrix. active: () bool, accumulate this sample (False on the initialising
            sample). sample: () int, the sample index if known outside a ``vmap`` (then the
            slot shift is a real branch); default the bank's own count.
    Returns:
        (state, stats): ``glr``, ``llr`` (H,) maxima over the window (0 when empty); ``age``
        (H,) int, samples since the onset of the GLR maximum, ``slot`` (H,) its slot;
        ``nu_hat`` (H,) size estimate there; ``C_llr`` (H,) ``C`` at the LLR maximum;
        ``C_ref`` (H,) ``C`` of the slot ``cfg.ref_age``.
    """
    del K
    A = cfg.arrays()
    n_seen = st.n if sample is None else sample
    new = _is_new(cfg, n_seen)
    if cfg.stride == 1:
        d, C = _shift(st.d), _shift(st.C)
    else:
        d, C = jax.lax.cond(new, lambda t: tuple(_shift(a) for a in t), lambda t: t,
                            (st.d, st.C))
    phase = jnp.where(new, 0, st.phase + 1).astype(jnp.int32)
    age = jnp.arange(cfg.window) * cfg.stride + phase
    # G^T S^-1 x = (L^T G) . (L^T x) with S^-1 = L L^T: the whitened signature
    # Gw = L^T (H delta + D l_s) (W-J eqs. 16-18), one small product per slot instead of G,
    # S^-1 G and their contractions
    Lt = jnp.linalg.cholesky(Sinv).T
    Gw = (jnp.einsum("ij,hwj->hwi", Lt @ H, st.delta)
          + (jnp.asarray(A["sens"]) @ Lt.T)[:, None, :] * _meas_levels(cfg, phase)[:, :, None])
    act = active.astype(d.dtype)
    dk, Ck = jax.lax.reduce((Gw * (Lt @ innov)[None, None, :], Gw * Gw), (jnp.zeros((), d.dtype),) * 2,
                            lambda a, b: (a[0] + b[0], a[1] + b[1]), (2,))
    d = d + act * dk
    C = C + act * Ck
    valid = (age <= st.k)[None, :]
    ok = valid & (C > 1e-300)
    glr = jnp.where(ok, d * d / jnp.where(ok, C, 1.0), 0.0)
    nu0 = jnp.asarray(A["nu0"])[:, None]
    llr = jnp.where(valid, nu0 * d - 0.5 * nu0 * nu0 * C, -jnp.inf)
    ig = jnp.argmax(glr, axis=1)
    il = jnp.argmax(llr, axis=1)
    take = lambda a, i: jnp.take_along_axis(a, i[:, None], axis=1)[:, 0]  # noqa: E731
    Cg = take(C, ig)
    stats = {"glr": take(glr, ig), "llr": jnp.maximum(take(llr, il), 0.0),
             "age": ig * cfg.stride + phase, "slot": ig,
             "nu_hat": jnp.where(Cg > 1e-300, take(d, ig) / jnp.where(Cg > 1e-300, Cg, 1.0),
                                 0.0),
             "C_llr": take(C, il), "C_ref": C[:, cfg.ref_age]}
    return dataclasses.replace(st, d=d, C=C, k=st.k + active.astype(jnp.int32), n=st.n + 1,
                               phase=phase), stats


def posterior(cfg: GLRConfig, st: BankState, K: Array, H: Array, h: Array, slot: Array
              ) -> Array:
    """``delta+ = delta - K G`` (ns,) of hypothesis ``h``, slot ``slot`` after the measurement
    step with gain ``K`` (ns, n) (the error-state effect a confirmed fault corrects)."""
    A = cfg.arrays()
    delta = st.delta[h, slot]
    lm = _meas_levels(cfg, st.phase)[h, slot]
    return delta - K @ (H @ delta + jnp.asarray(A["sens"])[h] * lm)


def time_step(cfg: GLRConfig, st: BankState, F: Array, Gu: Array, K: Array, H: Array,
              sample: Array | None = None) -> BankState:
    """The measurement's correction and the propagation over one hold, in one pass:
    ``delta <- F (delta - K G) + Gu b l_a = F (I - K H) delta - F K D l_s + Gu b l_a``; then
    the slots move by one when the next sample opens a new onset.

    ``F`` (ns, ns) and ``Gu`` (ns, m) are the EKF's Jacobians of the hold's prediction;
    ``K`` (ns, n) and ``H`` (n, ns) the gain and output matrix of the preceding
    :func:`measurement_step` (zero ``K``: no correction); ``sample``: that step's sample index, as
    given to it (default the bank's count)."""
    A = cfg.arrays()
    gb = jnp.asarray(A["act"]) @ Gu.T  # (H, ns)
    if cfg.stride == 1:
        l_act = jnp.asarray(A["l_act"])
    else:
        l_act = levels(cfg, jnp.arange(cfg.window) * cfg.stride + st.phase + 0.5, "actuator")
    FK = F @ K
    Phi = F - FK @ H
    c = (gb[:, None, :] * l_act[:, :, None]
         - (jnp.asarray(A["sens"]) @ FK.T)[:, None, :] * _meas_levels(cfg, st.phase)[:, :, None])
    delta = jnp.einsum("ij,hwj->hwi", Phi, st.delta) + c
    if cfg.stride == 1:
        delta = _shift(delta)
    else:
        nxt = _is_new(cfg, st.n if sample is None else sample + 1)
        delta = jax.lax.cond(nxt, _shift, lambda a: a, delta)
    return dataclasses.replace(st, delta=delta)


def default_hypotheses(classes: Sequence[str], templates: dict[str, dict]) -> tuple:
    """Hypotheses for the study's fault classes from their fault specs (``kind``,
    ``target``, ``channel``, ``magnitude``, ``duration``); the class ``none`` is skipped.
    Kinds other than step/ramp_hold are refused."""
    out = []
    for c in classes:
        if c == "none":
            continue
        f = templates[c]
        kind = f.get("kind", "step")
        if kind not in PROFILES:
            raise ValueError(f"class {c!r}: the GLR bank models step and ramp_hold faults, "
                             f"got kind {kind!r}")
        out.append(Hypothesis(c, f.get("target", "actuator"), int(f.get("channel", 0)), kind,
                              float(f.get("duration", 0.0) or 0.0),
                              float(f.get("magnitude", 1.0))))
    return tuple(out)
