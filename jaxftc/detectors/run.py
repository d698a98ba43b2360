"""The closed loop with the EKF + GLR detector in the same scan, one jitted ``vmap`` per batch.

Per noise hold ``b`` (``hold_steps`` loop steps of ``dt``, ``Ts = hold_steps dt``):

1. draw the hold's noise and current increments exactly as :func:`jaxftc.simulate.driver._draws`
   (the same realisation as :func:`jaxftc.simulate.simulate` and the Monte Carlo studies);
2. sample the sensor once, ``y_b = measure(x(t_b), t_b, nu_b)`` at the start of the hold (the
   value the loop itself reads there; values within a hold are never used);
3. EKF update with ``y_b`` and the GLR bank's measurement step (skipped at ``b = 0``, where
   the filter starts from ``y_0``);
4. an inner ``lax.scan`` of the loop's RK4 step over the hold, summing the commanded input
   ``tau`` as the plant integrates it (RK4-stage-weighted, :func:`rk4_step_tau`);
5. EKF prediction over the hold with the averaged input, the bank's time step.

Outputs per hold (``nb = n_steps / hold_steps`` samples): ``glr``, ``llr``, ``age``,
``nu_hat``, ``C_llr`` (nb, H) and ``nis`` (nb,), optionally the posterior state ``s`` (nb, 3m).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import Array  # noqa: E402

from jaxftc import sv  # noqa: E402
from jaxftc.closedloop import (  # noqa: E402
    LoopConfig,
    LoopParams,
    as_tuples,
    initial_state,
    measure,
    rk4_step,
)
from jaxftc.detectors import accommodation, ekf, glr  # noqa: E402
from jaxftc.simulate import Baked, CompileCache, SimSpec  # noqa: E402
from jaxftc.simulate.driver import _draws  # noqa: E402

#: detector settings (all configurable by keyword)
DEFAULTS = {
    "window_s": 20.0,   # s, candidate onsets over the last window_s seconds (hold resolution)
    "substeps": 1,      # RK4 steps per hold in the EKF prediction
    "stride": 1,        # holds between candidate onsets (1: hold resolution)
    "input_weighting": "stage",  # the input over a hold: RK4-stage-weighted ("start": not)
    "q_v": 0.0,         # extra velocity process noise intensity (model error)
    "dc_rel0": 0.2,     # initial current std as a fraction of |dc_nom| ...
    "dc_abs0": 1e-3,    # ... plus this (N)
    "sigma": None,      # measurement std per output (None: the scenario's noise)
    "sigma_floor": 0.01 * (0.01 / 0.1) ** 0.5,  # ... of a scenario without noise: a stated
    # model-error floor, 1 % of the thesis' noise (PSD 0.01, Ts 0.1 s: sigma 0.316)
    "q_w": None,        # current random-walk intensity (None: the scenario's)
}
#: a plant without a current (every q_w = 0 and dc_nom = 0, e.g. the arm): the filter's
#: disturbance state gets this random walk (N^2/s, N^2 m^2/s) and initial std (N, N m) unless
#: q_w / dc_abs0 are given; with none its process noise is zero, its gain decays to zero and
#: any unmodelled torque (model error, a fault) makes it diverge (docs/detectors.md, the arm)
NO_CURRENT = {"q_w": 1e-3, "dc_abs0": 1.0}


INPUT_WEIGHTINGS = ("stage", "start")


@dataclasses.dataclass(frozen=True)
class DetectorSpec:
    """Static description of a detector run (hashable: a jit static argument).

    Attributes: sim (the loop's :class:`SimSpec`), ekf, glr (configs), n_blocks (holds
    simulated), enabled (False: the loop alone, for cost comparisons), record_state;
    accommodate_stat (``"glr"``/``"llr"``) and confirm (samples) of the sequential-fault
    accommodation (used only when thresholds are given to :func:`simulate_one`);
    input_weighting: the detector's input over a hold is the mean over its steps of the
    RK4-stage-weighted commanded input (``"stage"``, :func:`rk4_step_tau`) or of its value at
    the start of each step (``"start"``).
    """

    sim: SimSpec
    ekf: ekf.EKFConfig
    glr: glr.GLRConfig
    n_blocks: int
    enabled: bool = True
    record_state: bool = False
    accommodate_stat: str = "glr"
    confirm: int = 10
    input_weighting: str = "stage"

    def __post_init__(self):
        if self.input_weighting not in INPUT_WEIGHTINGS:
            raise ValueError(f"unknown input_weighting {self.input_weighting!r}; valid: "
                             f"{list(INPUT_WEIGHTINGS)}")


def make_spec(params: LoopParams, spec: SimSpec, hypotheses: tuple, *,
              window_s: float = DEFAULTS["window_s"], substeps: int = DEFAULTS["substeps"],
              enabled: bool = True, record_state: bool = False,
              t_final: float | None = None, ref_age_s: float = 15.0,
              stride: int = 1, input_weighting: str = "stage") -> DetectorSpec:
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
    return DetectorSpec(sim, ecfg, gcfg, nb, enabled, record_state,
                        input_weighting=input_weighting)


def bank_config(Ts: float, m: int, Ds, hypotheses: tuple, window_s: float, stride: int,
                ref_age_s: float) -> glr.GLRConfig:
    """The bank's :class:`~jaxftc.detectors.glr.GLRConfig`: ``round(window_s / Ts / stride)``
    candidate onsets (at least one), ``Ds`` (n, p) the sensor-fault directions, ``C_ref``
    reported for an onset ``ref_age_s`` ago."""
    W = max(int(round(window_s / Ts / stride)), 1)
    D = np.asarray(Ds, dtype=float)
    return glr.GLRConfig(tuple(hypotheses), W, Ts, int(m),
                         tuple(tuple(float(v) for v in r) for r in D),
                         min(int(round(ref_age_s / Ts / stride)), W - 1), int(stride))


def make_params(params: LoopParams, spec: SimSpec, **kw) -> ekf.EKFParams:
    """:class:`EKFParams` from the (nominal) loop: the observers' model, ``C_out``, the
    scenario's noise ``sigma`` and ``q_w`` (or ``sigma=``/``q_w=`` overrides; a scenario
    without noise gets ``sigma_floor``, the stated model-error floor), ``dc_nom``;
    keywords of :data:`DEFAULTS`; a plant without a current gets :data:`NO_CURRENT`. Refuses
    negative covariances."""
    st = {**DEFAULTS, **{k: v for k, v in kw.items() if v is not None}}
    unknown = set(kw) - set(DEFAULTS)
    for k in ("window_s", "substeps", "stride", "input_weighting"):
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


def rk4_step_tau(p: LoopParams, cfg: LoopConfig, X, t: Array, dt: float, nu, dc):
    """:func:`jaxftc.closedloop.rk4_step` with ``stage="tau"``: the step and the input as the
    plant integrates it over the step, the RK4-weighted commanded input ``(tau_1 + 2 tau_2 +
    2 tau_3 + tau_4) / 6`` (m,) of the four stages (the input chatters within a step; its
    value at the start of the step is biased)."""
    return rk4_step(p, cfg, X, t, dt, nu, dc, stage="tau")


def simulate_one(params: LoopParams, ep: ekf.EKFParams, key: Array, ds: DetectorSpec,
                 thr: Array | None = None) -> dict:
    """One realisation with the detector (pure). Returns per-hold outputs (see module doc)
    and ``ok`` () bool (finite loop state).

    With ``thr`` (H,) (thresholds of the statistic ``ds.accommodate``), sequential faults
    are accommodated (W-J's direct incorporation): when hypothesis ``h`` has had the largest
    positive exceedance for ``ds.confirm`` samples, its estimate ``(nu_hat, theta_hat)`` is
    added to the filter's model (input ``+ nu b l_a``, or output ``- nu D l_s``), the state
    estimate corrected by ``nu delta`` and ``P`` by ``delta delta^T / C``, and the bank
    restarted; outputs ``fired`` (nb,) (hypothesis index or -1) and ``fired_nu``."""
    spec = ds.sim
    dtype = params.x0.dtype
    hold = spec.hold_steps
    m, Hn = params.model.m, len(ds.glr.hypotheses)
    H = ekf.output_matrix(ep)
    nu0, _ = _draws(params, spec, key, jnp.zeros((), jnp.int32), 1)
    X0 = as_tuples(initial_state(params, spec.loop, nu0))
    dc0 = sv.vec(params.current.dc0.astype(dtype))
    y0 = sv.arr(measure(params, X0.x, jnp.zeros((), dtype), sv.vec(nu0)))
    s0, P0 = ekf.initial(ep, y0)
    bank0 = glr.init_state(ds.glr, s0.shape[0], dtype)
    z = jnp.zeros(Hn, dtype)
    acc0 = (z, z, z, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
    accommodate = thr is not None and ds.enabled

    def block(c, b):
        X, dc, s, P, bank, acc = c
        nu, incs = _draws(params, spec, key, b, hold)
        nu = sv.vec(nu)
        tb = (b * hold).astype(dtype) * spec.dt
        out = {}
        if ds.enabled:
            y = sv.arr(measure(params, X.x, tb, nu))
            if accommodate:
                y = y - _compensation(ds, acc, tb, "sens", y.shape[0])
            upd = ekf.update(ep, s, P, y)
            first = b == 0
            s = jnp.where(first, s, upd["s"])
            P = jnp.where(first, P, upd["P"])
            K = jnp.where(first, 0.0, upd["K"])
            bank, stats = glr.measurement_step(ds.glr, bank, upd["innov"], upd["Sinv"], K, H,
                                               ~first, b)
            out = {**stats, "nis": jnp.where(first, jnp.nan, upd["nis"])}
            if accommodate:
                s, P, bank, acc, fired, fnu = _accommodate(ds, thr, stats, s, P, bank, acc, tb,
                                                           K, H)
                out.update(fired=fired, fired_nu=fnu)
                K = jnp.where(fired >= 0, 0.0, K)  # a restarted bank has nothing to correct
            if ds.record_state:
                out["s"] = s

        def inner(ci, xs):
            i, inc = xs
            Xi, dci, usum = ci
            t = (b * hold + i).astype(dtype) * spec.dt
            if ds.input_weighting == "stage":
                Xn, _, tau = rk4_step(params, spec.loop, Xi, t, spec.dt, nu, dci,
                                      stage="tau")
            else:
                Xn, sig = rk4_step(params, spec.loop, Xi, t, spec.dt, nu, dci)
                tau = sv.arr(sig["tau"])
            return (Xn, sv.add(dci, sv.vec(inc)), usum + tau), None

        usum0 = jnp.zeros(m, dtype)
        (X, dc, usum), _ = jax.lax.scan(inner, (X, dc, usum0), (jnp.arange(hold), incs))
        if ds.enabled:
            u = usum / hold
            if accommodate:
                u = u + _compensation(ds, acc, tb + 0.5 * ds.ekf.Ts, "act", m)
            pr = ekf.predict(ep, ds.ekf, s, P, u)
            s, P = pr["s"], pr["P"]
            bank = glr.time_step(ds.glr, bank, pr["F"], pr["Gu"], K, H, b)
        return (X, dc, s, P, bank, acc), out

    carry, outs = jax.lax.scan(block, (X0, dc0, s0, P0, bank0, acc0), jnp.arange(ds.n_blocks))
    xs = jnp.stack([jnp.asarray(v) for v in sv.vec(carry[0].x)])
    outs["ok"] = jnp.all(jnp.isfinite(xs)) & jnp.all(jnp.abs(xs) < 1e8)
    return outs


def _accommodate(ds: DetectorSpec, thr: Array, stats: dict, s: Array, P: Array,
                 bank: glr.BankState, acc: tuple, tb: Array, K: Array, H: Array):
    """:func:`jaxftc.detectors.accommodation.accommodate` with the spec's settings."""
    return accommodation.accommodate(ds.glr, ds.ekf.Ts, ds.accommodate_stat, ds.confirm, thr,
                                     stats, s, P, bank, acc, tb, K, H)


def _compensation(ds: DetectorSpec, acc: tuple, t: Array, what: str, n: int) -> Array:
    """:func:`jaxftc.detectors.accommodation.compensation` of the spec's bank and the
    accommodation's carry ``acc``."""
    return accommodation.compensation(ds.glr, acc[0], acc[1], acc[2], t, what, n)


def _batch(dyn, ep, keys, thr, ds: DetectorSpec, baked: Baked):
    def one(d, k):
        return simulate_one(baked.rebuild(d), ep, k, ds, thr)

    return jax.vmap(one, in_axes=(baked.axes, 0))(dyn, keys)


_batch_jit = jax.jit(_batch, static_argnames=("ds", "baked"))
#: compiled detector batches of recent configurations (bounded, like run_batch's)
_COMPILED = CompileCache(16)


def run_batch(params: LoopParams, ep: ekf.EKFParams, keys: Array, ds: DetectorSpec,
              params_axes=None, thr=None, shard: bool = True) -> tuple[dict, float, float]:
    """Run a batch (keys (B,)) as one compiled program, sharded over the devices
    (:mod:`jaxftc.sharding`: padded to a multiple of their number, trimmed after); shared
    leaves of ``params`` are folded in as constants (:class:`jaxftc.simulate.Baked`),
    ``params_axes`` marks the batched ones; ``thr`` (H,) turns on the accommodation of
    :func:`simulate_one`. Returns ``({name: np.ndarray (B, ...)}, compile_s, run_s)``."""
    from jaxftc import sharding as shd

    baked = Baked(params, params_axes)
    dyn = baked.dynamic_leaves(params)
    if thr is not None:
        thr = jnp.asarray(thr, params.x0.dtype)
    B = keys.shape[0]
    dyn, keys, sh = shd.shard_inputs(dyn, baked.axes, keys, shard)
    leaves, tdef = jax.tree_util.tree_flatten((dyn, ep, keys, thr))
    ck = (ds, baked, tdef, tuple((np.shape(x), str(x.dtype)) for x in leaves), sh)
    prog, compile_s = _COMPILED.get(
        ck, lambda: _batch_jit.lower(dyn, ep, keys, thr, ds, baked).compile())
    t0 = time.perf_counter()
    res = jax.block_until_ready(prog(dyn, ep, keys, thr))
    run_s = time.perf_counter() - t0
    res = shd.gather(res, B, sh)
    return {k: np.asarray(v) for k, v in res.items()}, compile_s, run_s


def hypotheses_from_faults(classes, templates) -> tuple:
    """GLR hypotheses of the study's classes from montecarlo's class templates
    (:func:`jaxftc.studies.class_faults`, one row per class)."""
    from jaxftc.faults import KINDS

    specs = {}
    for i, c in enumerate(classes):
        if c == "none":
            continue
        act = np.asarray(templates.act_dir[i])
        sens = np.asarray(templates.fs_col[i])
        is_act = bool(np.any(act != 0))
        specs[c] = {"kind": KINDS[int(templates.kind[i])],
                    "target": "actuator" if is_act else "sensor",
                    "channel": int(np.argmax(np.abs(act if is_act else sens))),
                    "magnitude": float(templates.magnitude[i]),
                    "duration": float(templates.duration[i])}
    return glr.default_hypotheses(classes, specs)


def select(hyps: tuple, names: Mapping | list | None) -> tuple:
    """The hypotheses named in ``names`` (all when None); unknown names are refused."""
    if names is None:
        return hyps
    known = {h.name: h for h in hyps}
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown hypothesis {bad}; valid: {list(known)}")
    return tuple(known[n] for n in names)
