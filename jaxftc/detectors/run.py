"""The watching loop: the closed loop with the EKF + GLR bank as its *monitor*, one jitted
``vmap`` per batch.

The bank is :func:`jaxftc.detectors.active.glr_observer` of a configuration with
``monitor=True``, run by the one scan driver (:func:`jaxftc.simulate.simulate`) beside the
loop's own observers (:attr:`jaxftc.closedloop.LoopConfig.monitor`): the controller uses the
loop's observers, the bank only watches. Per noise hold ``b`` (``hold_steps`` loop steps of
``dt``, ``Ts = hold_steps dt``) the driver draws the hold's noise and current increments (the
realisation of :func:`jaxftc.simulate.simulate` and the Monte Carlo studies), samples the
sensor once at the hold's start, ``y_b = measure(x(t_b), t_b, nu_b)``, and calls the
monitor's sample: the EKF prediction over the previous hold with the mean RK4-stage-weighted
commanded input (its integral ``U`` is the monitor's continuous state), the bank's time step,
the update with ``y_b`` and the bank's measurement step (none at ``b = 0``, where the filter
starts from ``y_0``), and with thresholds the sequential accommodation. The hold's ``Ts /
dt`` RK4 steps follow.

Outputs per hold (``nb = n_steps / hold_steps`` samples): ``glr``, ``llr``, ``age``,
``nu_hat``, ``C_llr``, ``C_ref`` (nb, H) and ``nis`` (nb,), optionally the posterior state
``s`` (nb, 3m); with thresholds ``fired``, ``fired_nu`` (nb,) and ``acc_nu`` (nb, H).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import Array  # noqa: E402

from jaxftc.closedloop import LoopParams  # noqa: E402
from jaxftc.detectors import active, ekf, glr  # noqa: E402
from jaxftc.detectors.settings import DEFAULTS, NO_CURRENT, bank_config  # noqa: E402
from jaxftc.simulate import Baked, CompileCache, SimSpec  # noqa: E402
from jaxftc.simulate.driver import simulate  # noqa: E402


@dataclasses.dataclass(frozen=True)
class DetectorSpec:
    """Static description of a detector run (hashable: a jit static argument).

    Attributes: sim (the loop's :class:`SimSpec`, without the monitor), ekf, glr (configs),
    n_blocks (holds simulated), enabled (False: the loop alone, for cost comparisons),
    record_state (output the posterior ``s``); accommodate_stat (``"glr"``/``"llr"``) and
    confirm (samples) of the sequential-fault accommodation (used only when thresholds are
    given to :func:`simulate_one`).
    """

    sim: SimSpec
    ekf: ekf.EKFConfig
    glr: glr.GLRConfig
    n_blocks: int
    enabled: bool = True
    record_state: bool = False
    accommodate_stat: str = "glr"
    confirm: int = 10

    def monitor(self, thr=None):
        """The bank as the loop's monitor (:func:`jaxftc.detectors.active.glr_observer`):
        thresholds ``thr`` (H,) (concrete numbers: part of the program; None: every one inf,
        the bank only watches)."""
        H = len(self.glr.hypotheses)
        T = (math.inf,) * H if thr is None else tuple(float(v) for v in np.asarray(thr))
        return active.glr_observer(active.GLRObserverConfig(
            self.glr, self.ekf, T, self.accommodate_stat, self.confirm, monitor=True,
            record_state=self.record_state))

    def spec(self, thr=None) -> SimSpec:
        """The driver's :class:`SimSpec`: the loop with the bank as its monitor
        (:meth:`monitor`), its per-hold outputs as samples (``enabled`` False: the loop
        alone)."""
        if not self.enabled:
            return self.sim
        loop = dataclasses.replace(self.sim.loop, monitor=self.monitor(thr))
        return dataclasses.replace(self.sim, loop=loop, samples=True)


def make_spec(params: LoopParams, spec: SimSpec, hypotheses: tuple, *,
              window_s: float = DEFAULTS["window_s"], substeps: int = DEFAULTS["substeps"],
              enabled: bool = True, record_state: bool = False,
              t_final: float | None = None, ref_age_s: float = 15.0,
              stride: int = 1) -> DetectorSpec:
    """:class:`DetectorSpec` for the loop ``(params, spec)`` (run over ``t_final``, default
    the spec's; ``C_ref`` is reported for an onset ``ref_age_s`` ago); refuses a window longer than the run or a run not a whole number of holds."""
    Ts = spec.hold_steps * spec.dt
    tf = spec.t_final if t_final is None else float(t_final)
    nb = int(round(tf / Ts))
    if nb < 1 or abs(nb * Ts - tf) > 1e-9 * max(tf, 1.0):
        raise ValueError(f"t_final = {tf} s must be a whole number (>= 1) of holds Ts = {Ts} s")
    if stride < 1:
        raise ValueError(f"stride must be >= 1 hold, got {stride}")
    W = int(round(window_s / Ts / stride))
    if not window_s > 0 or W < 1:
        raise ValueError(f"window_s must be at least one hold (Ts = {Ts} s), got {window_s}")
    if W * stride > nb:
        raise ValueError(f"detector window {window_s} s is longer than the run ({tf} s)")
    for h in hypotheses:
        if not isinstance(h, glr.Hypothesis):
            raise ValueError(f"unknown hypothesis {h!r}: expected a glr.Hypothesis")
    gcfg = bank_config(Ts, int(params.model.m), params.design.Ds, hypotheses, window_s,
                       stride, ref_age_s)
    ecfg = ekf.EKFConfig(Ts, int(substeps), params.current.mapping == "force")
    sim = dataclasses.replace(spec, n_steps=nb * spec.hold_steps, reduce=(), exceed=(),
                              record=(), decimate=0)
    return DetectorSpec(sim, ecfg, gcfg, nb, enabled, record_state)


def make_params(params: LoopParams, spec: SimSpec, **kw) -> ekf.EKFParams:
    """:class:`EKFParams` from the (nominal) loop: the observers' model, ``C_out``, the
    scenario's noise ``sigma`` and ``q_w`` (or ``sigma=``/``q_w=`` overrides; a scenario
    without noise gets ``sigma_floor``, the stated model-error floor), ``dc_nom``;
    keywords of :data:`DEFAULTS`; a plant without a current gets :data:`NO_CURRENT`. Refuses
    negative covariances."""
    st = {**DEFAULTS, **{k: v for k, v in kw.items() if v is not None}}
    unknown = set(kw) - set(DEFAULTS)
    for k in ("window_s", "substeps", "stride"):
        st.pop(k)
    if unknown:
        raise ValueError(f"unknown detector setting(s) {sorted(unknown)}; valid: "
                         f"{sorted(DEFAULTS)}")
    m = params.model.m
    dt = params.x0.dtype
    sigma = params.noise.sigma if st["sigma"] is None else st["sigma"]
    if st["sigma"] is None and not np.any(np.asarray(sigma) != 0):
        sigma = st["sigma_floor"]  # a noise-free scenario: the model-error floor
    sigma = jnp.broadcast_to(jnp.asarray(sigma, dt), (2 * m,))
    if not np.any(np.asarray(params.current.q_w) != 0) and \
            not np.any(np.asarray(params.current.dc_nom) != 0):
        st = {**st, **{k: v for k, v in NO_CURRENT.items() if kw.get(k) is None}}
    q_w = params.current.q_w if st["q_w"] is None else st["q_w"]
    q_w = jnp.broadcast_to(jnp.asarray(q_w, dt), (m,))
    dc_nom = jnp.asarray(params.current.dc_nom, dt)
    ep = ekf.EKFParams(params.model, jnp.asarray(params.design.C_out, dt), sigma, q_w,
                       jnp.broadcast_to(jnp.asarray(st["q_v"], dt), (m,)), dc_nom,
                       float(st["dc_rel0"]) * jnp.abs(dc_nom) + float(st["dc_abs0"]))
    ekf.check_params(ep)
    return ep


def simulate_one(params: LoopParams, ep: ekf.EKFParams, key: Array, ds: DetectorSpec,
                 thr=None) -> dict:
    """One realisation with the detector (pure): the one scan driver
    (:func:`jaxftc.simulate.simulate`) with the bank as the loop's monitor (:meth:`DetectorSpec.
    spec`), the filter's numbers ``ep`` in ``LoopParams.user["monitor"]``. Returns the
    per-hold outputs (see module doc) and ``ok`` () bool (:attr:`jaxftc.simulate.SimResult.
    ok`: finite, bounded loop state, finite bank).

    With ``thr`` (H,) (concrete thresholds of the statistic ``ds.accommodate_stat``),
    sequential faults are accommodated (W-J's direct incorporation,
    :func:`jaxftc.detectors.accommodation.accommodate`): when hypothesis ``h`` has had the
    largest positive exceedance for ``ds.confirm`` samples, its estimate ``(nu_hat,
    theta_hat)`` is added to the filter's model (input ``+ nu b l_a``, or output ``- nu D
    l_s``), the state estimate corrected by ``nu delta`` and ``P`` by ``delta delta^T / C``,
    and the bank restarted; outputs ``fired`` (nb,) (hypothesis index or -1), ``fired_nu``
    and ``acc_nu`` (nb, H)."""
    if ds.enabled:
        params = dataclasses.replace(params, user={**params.user, "monitor": {"ekf": ep}})
    res = simulate(params, key, ds.spec(thr))
    return {**res.samples, "ok": res.ok}


def _batch(dyn, ep, keys, ds: DetectorSpec, baked: Baked, thr: tuple | None):
    def one(d, k):
        return simulate_one(baked.rebuild(d), ep, k, ds, thr)

    return jax.vmap(one, in_axes=(baked.axes, 0))(dyn, keys)


_batch_jit = jax.jit(_batch, static_argnames=("ds", "baked", "thr"))
#: compiled detector batches of recent configurations (bounded, like run_batch's)
_COMPILED = CompileCache(16)


def run_batch(params: LoopParams, ep: ekf.EKFParams, keys: Array, ds: DetectorSpec,
              params_axes=None, thr=None, shard: bool = True) -> tuple[dict, float, float]:
    """Run a batch (keys (B,)) as one compiled program, sharded over the devices
    (:mod:`jaxftc.sharding`: padded to a multiple of their number, trimmed after); shared
    leaves of ``params`` are folded in as constants (:class:`jaxftc.simulate.Baked`),
    ``params_axes`` marks the batched ones; ``thr`` (H,) (concrete: part of the program) turns
    on the accommodation of :func:`simulate_one`. Returns ``({name: np.ndarray (B, ...)},
    compile_s, run_s)``."""
    from jaxftc import sharding as shd

    baked = Baked(params, params_axes)
    dyn = baked.dynamic_leaves(params)
    if thr is not None:
        thr = tuple(float(v) for v in np.asarray(thr, dtype=float))
    B = keys.shape[0]
    dyn, keys, sh = shd.shard_inputs(dyn, baked.axes, keys, shard)
    leaves, tdef = jax.tree_util.tree_flatten((dyn, ep, keys))
    ck = (ds, baked, thr, tdef, tuple((np.shape(x), str(x.dtype)) for x in leaves), sh)
    prog, compile_s = _COMPILED.get(
        ck, lambda: _batch_jit.lower(dyn, ep, keys, ds, baked, thr).compile())
    t0 = time.perf_counter()
    res = jax.block_until_ready(prog(dyn, ep, keys))
    run_s = time.perf_counter() - t0
    res = shd.gather(res, B, sh)
    return {k: np.asarray(v) for k, v in res.items()}, compile_s, run_s


def select(hyps: tuple, names: Mapping | list | None) -> tuple:
    """The hypotheses named in ``names`` (all when None); unknown names are refused."""
    if names is None:
        return hyps
    known = {h.name: h for h in hyps}
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown hypothesis {bad}; valid: {list(known)}")
    return tuple(known[n] for n in names)
