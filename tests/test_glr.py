"""EKF + Willsky-Jones GLR detector (jaxftc.detectors): consistency, oracle, signatures,
thresholds and refused settings. One compiled closed-loop program shared by the module."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxftc import scenarios
from jaxftc import studies as mc
from jaxftc._pytree import pytree_dataclass
from jaxftc.detectors import accommodation, ekf, glr, settings
from jaxftc.detectors import run as R
from jaxftc.detectors import study as S
from jaxftc.plants.base import ELPlant

jax.config.update("jax_enable_x64", True)

T_FINAL = 16.0
PROTO = {"onset": (8.0, 11.0), "window": (1.0, 2.0), "transient": 4.0}
N_RUNS = 32


@pytree_dataclass
class DoubleIntegrator(ELPlant):
    """``m0 q'' = force``: no damping, no gravity (m = 1)."""

    m0: jax.Array
    m = 1

    def mass(self, q):
        return self.m0 * jnp.eye(1, dtype=q.dtype)

    def coriolis(self, q, qd):
        return jnp.zeros((1, 1), q.dtype)

    def damping(self, q, qd):
        return jnp.zeros((1, 1), q.dtype)

    def gravity(self, q):
        return jnp.zeros(1, q.dtype)


@pytest.fixture(scope="module")
def noisy():
    """Fault-free thesis-ch3-noise runs (nominal noise) with the detector: one compile."""
    sc = scenarios.load("thesis-ch3-noise")
    su = S.setup(sc, T_FINAL, window_s=4.0)
    proto = mc.Protocol(classes=("none",), templates=su.templates, onset=PROTO["onset"],
                        window=PROTO["window"], levels=np.full(len(su.prep.channels), np.inf))
    res = S.run(su, proto, N_RUNS, seed=11, chunk=N_RUNS // 2)  # the resume test's chunks
    return su, res


def test_ekf_nis_consistent(noisy):
    """Normalised innovation squared averages n_y = 6 within 5 % after the transient."""
    su, res = noisy
    k0 = int(PROTO["transient"] / su.Ts)
    nis = res["nis"][:, k0:]
    assert res["ok"].all()
    assert np.all(np.isfinite(nis))
    n_y = su.ep.sigma.shape[0]
    assert abs(nis.mean() / n_y - 1.0) < 0.05, nis.mean()


#: the threshold-calibration test: runs calibrating the thresholds and as many fresh runs
#: checking them, at a false-alarm target ALPHA_CAL (see the test's docstring for the power)
N_CAL, ALPHA_CAL = 240, 0.3


def predictive_interval(n_cal: int, n_fresh: int, alpha: float, confidence: float):
    """Central ``confidence`` interval of the false alarms among ``n_fresh`` fresh runs for
    thresholds set at ``alpha`` from ``n_cal`` runs: the threshold is the (m+1)-th largest of
    the calibration statistics (m = floor(alpha n_cal)), so its true exceedance rate is
    Beta(m + 1, n_cal - m) and the fresh count beta-binomial (the calibration's own sampling
    error included, which a binomial interval around alpha leaves out)."""
    from scipy import stats

    m = math.floor(alpha * n_cal)
    bb = stats.betabinom(n_fresh, m + 1, n_cal - m)
    return int(bb.ppf((1 - confidence) / 2)), int(bb.ppf(1 - (1 - confidence) / 2))


def test_predictive_interval_power():
    """The numbers the calibration test's docstring states: at N_CAL = 240, ALPHA_CAL = 0.3,
    99 %: acceptance 48..100 of 240; a true rate twice (0.6) or half (0.15) the target falls
    outside it with probability 1 - 8e-9 and 0.978 (binomial, exact); the target 0.3 itself
    with 2e-4."""
    from scipy import stats

    lo, hi = predictive_interval(N_CAL, N_CAL, ALPHA_CAL, 0.99)
    assert (lo, hi) == (48, 100)
    accept = lambda p: stats.binom.cdf(hi, N_CAL, p) - stats.binom.cdf(lo - 1, N_CAL, p)  # noqa: E731
    assert accept(ALPHA_CAL) > 0.99
    assert 1 - accept(2 * ALPHA_CAL) > 0.9999 and 1 - accept(ALPHA_CAL / 2) > 0.97


@pytest.fixture(scope="module")
def calibration(noisy):
    """2 N_CAL more fault-free runs (fresh seed 13) of the module's compiled program (same
    chunk: no compile): the first N_CAL calibrate, the other N_CAL check."""
    su, _ = noisy
    proto = mc.Protocol(classes=("none",), templates=su.templates, onset=PROTO["onset"],
                        window=PROTO["window"], levels=np.full(len(su.prep.channels), np.inf))
    res = S.run(su, proto, 2 * N_CAL, seed=13, chunk=N_RUNS // 2)
    return su, res


def test_thresholds_false_alarm_on_fresh_seeds(calibration):
    """Joint thresholds for ALPHA_CAL = 0.3 false alarms from 240 runs; on 240 other runs
    (fresh seeds) the false alarms of every variant lie in the 99 % predictive interval
    48..100 (:func:`predictive_interval`: the calibration's and the check's sampling error).

    Power (binomial, :func:`test_predictive_interval_power`): a build whose thresholds give
    twice the target rate (0.6) fails with probability 1 - 1e-8, half of it (0.15) 0.978
    (0.998 and 0.950 once the calibration's own error is averaged over: the thresholds of a
    broken build are as noisy as a correct one's). The "decision" variants calibrate on 4 pooled
    decision times per run, so their interval is conservative. (The 16-run version this
    replaces accepted 0..8 false alarms: true rates 0.02 and 0.4 passed with probability 1.00
    and 0.86.)"""
    su, res = calibration
    cal = {k: v[:N_CAL] for k, v in res.items() if isinstance(v, np.ndarray)}
    fresh = {k: v[N_CAL:] for k, v in res.items() if isinstance(v, np.ndarray)}
    s = S.summarize_thresholds(su, cal, alpha=ALPHA_CAL, confidence=0.99, **PROTO)
    lo, hi = predictive_interval(N_CAL, N_CAL, ALPHA_CAL, 0.99)
    for v in S.VARIANTS:
        assert s["far_pooled"][v]["rate"] <= ALPHA_CAL + 1e-12
        assert s["far_pooled"][v]["rate"] > ALPHA_CAL - 0.02  # the joint tail is not loose
        assert all(np.isfinite(t) and t > 0 for t in s["thresholds"][v].values())
    chk = S.false_alarm_check(su, fresh, s["thresholds"], confidence=0.99, **PROTO)
    for v, c in chk.items():
        assert c["n"] == N_CAL
        assert lo <= c["exceed"] <= hi, (v, c, (lo, hi))


def test_joint_thresholds_rate():
    rng = np.random.default_rng(0)
    X = rng.chisquare(1, size=(4000, 3))
    T, beta = S.joint_thresholds(X, 0.05)
    rate = np.mean(np.any(X > T, axis=1))
    assert rate <= 0.05 and rate > 0.045
    assert 0.05 / 3 * 0.9 < beta < 0.05
    with pytest.raises(ValueError, match="alpha"):
        S.joint_thresholds(X, 1.5)


def _oracle(cfg, seq, H):
    """Willsky-Jones sums per onset by explicit loops (NumPy): max over the window of the
    GLR d^2/C and of the known-size LLR, per sample and hypothesis."""
    A = cfg.arrays()
    T = len(seq)
    Hn, W, st = len(cfg.hypotheses), cfg.window, cfg.stride
    out_g, out_l = np.zeros((T, Hn)), np.zeros((T, Hn))
    for h in range(Hn):
        hyp = cfg.hypotheses[h]
        for th in range(0, T, st):  # candidate onsets every `stride` samples
            delta = np.zeros(H.shape[1])
            d = C = 0.0
            for k in range(th, T):
                innov, Sinv, K, F, Gu = seq[k]
                age = k - th
                G = H @ delta + A["sens"][h] * hyp.level(age * cfg.Ts)
                d += G @ Sinv @ innov
                C += G @ Sinv @ G
                if age < W * st:
                    g = d * d / C if C > 0 else 0.0
                    nu0 = A["nu0"][h]
                    out_g[k, h] = max(out_g[k, h], g)
                    out_l[k, h] = max(out_l[k, h], nu0 * d - 0.5 * nu0 ** 2 * C)
                delta = delta - K @ G
                la = hyp.level((age + 0.5) * cfg.Ts) if hyp.target == "actuator" else 0.0
                delta = F @ delta + (Gu @ A["act"][h]) * la
    return out_g, out_l


@pytest.mark.parametrize("stride", [1, 2])
def test_glr_against_numpy_oracle(stride):
    rng = np.random.default_rng(3)
    m, n, ns, T = 2, 4, 6, 11
    D = ((1.0,), (0.0,), (0.0,), (-1.0,))
    hyps = (glr.Hypothesis("a1", "actuator", 0, magnitude=0.7),
            glr.Hypothesis("a2", "actuator", 1, "ramp_hold", 0.3, magnitude=-1.2),
            glr.Hypothesis("s", "sensor", 0, "ramp_hold", 0.25, magnitude=2.0))
    cfg = glr.GLRConfig(hyps, window=4 if stride == 1 else 3, Ts=0.1, m=m, D=D, stride=stride)
    H = rng.normal(size=(n, ns))
    seq = []
    for _ in range(T):
        L = rng.normal(size=(n, n))
        Sinv = L @ L.T + n * np.eye(n)
        seq.append((rng.normal(size=n), Sinv, 0.3 * rng.normal(size=(ns, n)),
                    np.eye(ns) + 0.2 * rng.normal(size=(ns, ns)), rng.normal(size=(ns, m))))
    st = glr.init_state(cfg, ns)
    g_j, l_j = [], []
    meas = jax.jit(glr.measurement_step, static_argnums=0)
    tstep = jax.jit(glr.time_step, static_argnums=0)
    for innov, Sinv, K, F, Gu in seq:
        st, stats = meas(cfg, st, jnp.asarray(innov), jnp.asarray(Sinv),
                                         jnp.asarray(K), jnp.asarray(H), jnp.asarray(True))
        st = tstep(cfg, st, jnp.asarray(F), jnp.asarray(Gu), jnp.asarray(K), jnp.asarray(H))
        g_j.append(np.asarray(stats["glr"]))
        l_j.append(np.asarray(stats["llr"]))
    og, ol = _oracle(cfg, seq, H)
    np.testing.assert_allclose(np.array(g_j), og, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.array(l_j), np.maximum(ol, 0.0), rtol=1e-9, atol=1e-12)


def _di_filter(m0=2.0, Ts=0.1, sigma=(0.1, 0.05)):
    plant = DoubleIntegrator(jnp.asarray(m0))
    ep = ekf.EKFParams(plant, jnp.eye(2), jnp.asarray(sigma), jnp.asarray([1e-3]),
                       jnp.asarray([0.0]), jnp.asarray([0.0]), jnp.asarray([0.1]))
    return plant, ep, ekf.EKFConfig(Ts)


def test_signature_double_integrator_analytic():
    """With no filter feedback (K = 0) the signature of a unit step force is the double
    integrator's response: position (a Ts)^2 / (2 m0), velocity a Ts / m0 after a holds; the
    RK4 Jacobians are the exact discretisation."""
    m0, Ts = 2.0, 0.1
    plant, ep, cfg = _di_filter(m0, Ts)
    s = jnp.asarray([0.3, -0.2, 0.0])
    _, F, Gu = ekf.jacobians(plant, cfg, s, jnp.asarray([0.5]))
    np.testing.assert_allclose(F, [[1, Ts, Ts ** 2 / (2 * m0)], [0, 1, Ts / m0], [0, 0, 1]],
                               atol=1e-14)
    np.testing.assert_allclose(Gu[:, 0], [Ts ** 2 / (2 * m0), Ts / m0, 0.0], atol=1e-14)
    W = 6
    gcfg = glr.GLRConfig((glr.Hypothesis("fa1", "actuator", 0),), W, Ts, 1, ((0.0,), (0.0,)))
    H = ekf.output_matrix(ep)
    st = glr.init_state(gcfg, 3)
    meas = jax.jit(glr.measurement_step, static_argnums=0)
    tstep = jax.jit(glr.time_step, static_argnums=0)
    for k in range(W - 1):
        st, _ = meas(gcfg, st, jnp.zeros(2), jnp.eye(2), jnp.zeros((3, 2)), H, jnp.asarray(True))
        st = tstep(gcfg, st, F, Gu, jnp.zeros((3, 2)), H)
        # the prior at sample k + 1 (slots moved for it): slot i, onset i samples before it
        a = np.arange(k + 2) * Ts
        np.testing.assert_allclose(st.delta[0, :k + 2, 0], a ** 2 / (2 * m0), atol=1e-14)
        np.testing.assert_allclose(st.delta[0, :k + 2, 1], a / m0, atol=1e-14)


def test_signature_matches_filter_response():
    """Through the real Kalman filter (a linear plant): the innovations of a step of size
    nu from sample theta minus the fault-free ones are nu G_k(theta), so the bank estimates
    nu exactly at the true onset."""
    m0, Ts, nu, theta, T = 2.0, 0.1, 0.7, 3, 12
    plant, ep, cfg = _di_filter(m0, Ts)
    gcfg = glr.GLRConfig((glr.Hypothesis("fa1", "actuator", 0),), 10, Ts, 1, ((0.0,), (0.0,)))
    H = ekf.output_matrix(ep)
    update = jax.jit(ekf.update)
    predict = jax.jit(lambda ep, s, P, u: ekf.predict(ep, cfg, s, P, u))
    meas = jax.jit(glr.measurement_step, static_argnums=0)
    tstep = jax.jit(glr.time_step, static_argnums=0)

    def truth(fault):
        x, ys = np.array([0.1, 0.2]), []
        for k in range(T):
            ys.append(x.copy())
            f = nu if (fault and k >= theta) else 0.0
            x = np.array([x[0] + Ts * x[1] + Ts ** 2 / (2 * m0) * (0.3 + f),
                          x[1] + Ts / m0 * (0.3 + f)])
        return ys

    def filt(ys):
        s, P = ekf.initial(ep, jnp.asarray(ys[0]))
        recs = []
        for k, y in enumerate(ys):
            rec = {}
            if k:
                rec = update(ep, s, P, jnp.asarray(y))
                s, P = rec["s"], rec["P"]
            pr = predict(ep, s, P, jnp.asarray([0.3]))
            s, P = pr["s"], pr["P"]
            recs.append({**rec, "F": pr["F"], "Gu": pr["Gu"]})
        return recs

    f0, f1 = filt(truth(False)), filt(truth(True))
    st = glr.init_state(gcfg, 3)
    for k in range(T):
        K = jnp.zeros((3, 2)) if k == 0 else f0[k]["K"]
        if k == 0:  # the initialising sample, as in the driver
            st, _ = meas(gcfg, st, jnp.zeros(2), jnp.eye(2), K, H, jnp.asarray(False))
        else:
            st, stats = meas(gcfg, st, f1[k]["innov"] - f0[k]["innov"],
                                             f0[k]["Sinv"], f0[k]["K"], H, jnp.asarray(True))
            if k > theta + 1:
                assert int(stats["age"][0]) == k - theta
                np.testing.assert_allclose(float(stats["nu_hat"][0]), nu, rtol=1e-8)
                np.testing.assert_allclose(float(stats["glr"][0]),
                                           nu ** 2 * float(st.C[0, k - theta]), rtol=1e-8)
        st = tstep(gcfg, st, f0[k]["F"], f0[k]["Gu"], K, H)


def test_bad_settings_refused(noisy):
    su, _ = noisy
    p, spec = su.prep.built.params, su.prep.spec
    with pytest.raises(ValueError, match="longer than the run"):
        R.make_spec(p, spec, su.hyps, window_s=30.0, t_final=T_FINAL)
    with pytest.raises(ValueError, match="unknown hypothesis"):
        R.select(su.hyps, ["fa1", "fa9"])
    with pytest.raises(ValueError, match="unknown hypothesis"):
        R.make_spec(p, spec, ("fa1",), window_s=4.0, t_final=T_FINAL)
    with pytest.raises(ValueError, match="covariance"):
        R.make_params(p, spec, q_w=-1e-3)
    with pytest.raises(ValueError, match="covariance"):
        R.make_params(p, spec, sigma=[-0.3] * 6)
    with pytest.raises(ValueError, match="unknown detector setting"):
        R.make_params(p, spec, q_x=1.0)
    with pytest.raises(ValueError, match="whole number"):
        R.make_spec(p, spec, su.hyps, t_final=T_FINAL + 0.05)
    with pytest.raises(ValueError, match="target"):
        glr.Hypothesis("x", "valve", 0)
    with pytest.raises(ValueError, match="out of range"):
        glr.GLRConfig((glr.Hypothesis("fa4", "actuator", 3),), 5, 0.1, 3, ((0.0,),) * 6)
    with pytest.raises(ValueError, match="step and ramp_hold"):
        glr.default_hypotheses(["fa1"], {"fa1": {"kind": "drift"}})
    assert dataclasses.is_dataclass(su.ds)


def _accommodate(ds, thr, stats, s, P, bank, acc, tb, K, H):
    return accommodation.accommodate(ds.glr, ds.ekf.Ts, ds.accommodate_stat, ds.confirm, thr,
                                     stats, s, P, bank, acc, tb, K, H)


def _compensation(ds, acc, t, what, n):
    return accommodation.compensation(ds.glr, *acc, t, what, n)


def test_accommodation_step(noisy):
    """Sequential-fault accommodation: fires after ``confirm`` samples of the same largest
    exceedance, corrects the estimate by nu delta, records (nu, onset), restarts the bank;
    the compensation follows the hypothesis' profile."""
    su, _ = noisy
    ds = dataclasses.replace(su.ds, confirm=2)
    Hn, W, ns = len(su.hyps), ds.glr.window, 9
    rng = np.random.default_rng(5)
    bank = glr.BankState(jnp.asarray(rng.normal(size=(Hn, W, ns))),
                         jnp.asarray(rng.normal(size=(Hn, W))),
                         jnp.asarray(rng.uniform(1, 2, size=(Hn, W))), jnp.asarray(7),
                         jnp.asarray(7), jnp.asarray(0))
    thr = jnp.asarray([10.0, 10.0, 10.0, 10.0])
    stats = {"glr": jnp.asarray([1.0, 30.0, 2.0, 12.0]), "age": jnp.asarray([0, 5, 0, 3]),
             "slot": jnp.asarray([0, 5, 0, 3]),
             "nu_hat": jnp.asarray([0.0, 1.7, 0.0, 2.0])}
    s, P = jnp.zeros(ns), jnp.eye(ns)
    z = jnp.zeros(Hn)
    acc = (z, z, z, jnp.asarray(0), jnp.asarray(0))  # base, nu, onset, streak, candidate
    tb = jnp.asarray(20.0)
    K, Hm = rng.normal(size=(ns, 6)), rng.normal(size=(6, ns))
    s1, P1, b1, acc1, fired, _ = _accommodate(ds, thr, stats, s, P, bank, acc, tb, K, Hm)
    assert int(fired) == -1 and int(acc1[3]) == 1 and np.array_equal(s1, s)
    s2, P2, b2, acc2, fired, fnu = _accommodate(ds, thr, stats, s1, P1, bank, acc1, tb, K,
                                                Hm)
    assert int(fired) == 1 and float(fnu) == 1.7
    # the bank holds the prior signature: the correction uses delta+ = delta - K H delta
    # (fa2 is an actuator hypothesis: no sensor term)
    d = np.asarray(bank.delta[1, 5])
    d = d - K @ (Hm @ d)
    np.testing.assert_allclose(s2, 1.7 * d, rtol=1e-12)
    np.testing.assert_allclose(P2, np.eye(ns) + np.outer(d, d) / float(bank.C[1, 5]),
                               rtol=1e-12)
    # the sensor hypothesis' posterior has the profile's term D l_s(age) too
    l0 = float(ds.glr.arrays()["l_meas"][3, 30])
    d3 = np.asarray(bank.delta[3, 30])
    sens = np.asarray(ds.glr.arrays()["sens"][3])
    np.testing.assert_allclose(glr.posterior(ds.glr, bank, K, Hm, 3, 30),
                               d3 - K @ (Hm @ d3 + sens * l0), rtol=1e-12)
    assert l0 > 0
    assert float(acc2[0][1]) == 0.0 and float(acc2[1][1]) == 1.7
    assert abs(float(acc2[2][1]) - (20.0 - 5 * su.Ts)) < 1e-12
    assert float(jnp.abs(b2.delta).max()) == 0.0 and int(b2.k) == 0
    # a later confirmation of the same hypothesis freezes the earlier part at its level now
    # (fs, a 10 s ramp: half-way at 5 s, 1.5) and adds the remainder's present level, held
    # (nu_hat 2.0 times its ramp's 0.3 s / 10 s: 0.06), not a ramp from its young onset
    acc3 = (z, z.at[3].set(3.0), z.at[3].set(10.0), jnp.asarray(1), jnp.asarray(3))
    stats3 = {**stats, "glr": jnp.asarray([1.0, 2.0, 2.0, 30.0])}
    _, _, _, acc4, fired, _ = _accommodate(ds, thr, stats3, s, P, bank, acc3,
                                           jnp.asarray(15.0), K, Hm)
    assert int(fired) == 3
    assert abs(float(acc4[0][3]) - (1.5 + 2.0 * 0.03)) < 1e-12 and float(acc4[1][3]) == 0.0
    assert abs(float(acc4[2][3]) - (15.0 - 3 * su.Ts)) < 1e-12
    # the sensor ramp (fs: 10 s to 3) half-way, along Ds
    nu = jnp.zeros(Hn).at[3].set(3.0)
    on = jnp.zeros(Hn).at[3].set(10.0)
    base = jnp.zeros(Hn).at[3].set(0.25)  # a frozen earlier part adds to it
    comp = _compensation(ds, (base, nu, on), jnp.asarray(15.0), "sens", 6)
    np.testing.assert_allclose(comp, 1.75 * np.asarray(su.prep.built.params.design.Ds)[:, 0])
    assert float(jnp.abs(_compensation(ds, (base, nu, on), jnp.asarray(15.0), "act",
                                         3)).max()) == 0


def test_study_resumes_to_the_identical_result(noisy, tmp_path):
    """The GLR threshold study in chunks with a NetCDF store: interrupted after one chunk
    (max_chunks) and resumed: the same statistics, bit for bit, as the uninterrupted
    in-memory runs (the fixture's, same seed), and the same thresholds; the file carries CF
    attributes and the summary; other arguments over its chunks are refused."""
    import xarray as xr

    su, res = noisy
    sc = scenarios.load("thesis-ch3-noise")
    kw = dict(seed=11, chunk=N_RUNS // 2, alpha=0.2, t_final=T_FINAL, window_s=4.0, **PROTO)
    out = tmp_path / "thr.nc"
    assert S.thresholds(sc, N_RUNS, out=str(out), max_chunks=1, **kw) is None
    chunks = sorted((tmp_path / "thr.nc.chunks").glob("chunk_*.nc"))
    assert len(chunks) == 1 and not out.exists()
    a = S.thresholds(sc, N_RUNS, out=str(out), **kw)
    assert (a["chunks_loaded"], a["chunks_done"]) == (1, 1)
    for f in ("glr", "llr", "C_ref"):
        assert np.array_equal(a["dataset"][f].values, res[f]), f
    ref = S.summarize_thresholds(su, res, alpha=0.2, confidence=0.95, **PROTO)
    assert a["thresholds"] == ref["thresholds"]
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.attrs["detector"] == "glr" and ds.attrs["Conventions"] == "CF-1.8"
        assert ds["glr"].dims == ("realisation", "sample", "hypothesis")
        assert ds["sample"].attrs["units"] == "s" and "long_name" in ds["llr"].attrs
        saved = json.loads(ds.attrs["summary_json"])["thresholds"]
    assert S.check_thresholds(saved, su.names) == ref["thresholds"]
    from jaxftc.cli.detector import read_thresholds

    assert read_thresholds(str(out)) == ref["thresholds"]  # --thresholds-file FILE.nc
    (tmp_path / "smo.json").write_text(json.dumps({"thresholds": {"fa1": 1.0}}))
    with pytest.raises(ValueError, match="not GLR thresholds"):
        read_thresholds(str(tmp_path / "smo.json"))
    with pytest.raises(ValueError, match="not GLR thresholds"):
        S.check_thresholds({"fa1": 1.0}, su.names)
    with pytest.raises(ValueError, match="no threshold for the hypotheses"):
        S.check_thresholds({v: {"fa1": 1.0} for v in S.VARIANTS}, su.names)
    with pytest.raises(ValueError, match="other arguments"):
        S.thresholds(sc, N_RUNS, out=str(out), **{**kw, "seed": 12})


def test_store_memory_estimate_bounds_the_measured_peak(noisy):
    """The GLR store's memory estimate (refusing too-large work before compiling) counts the
    stored arrays (their analytic size: 3 hypothesis-wise fields nb x H and the NIS nb per
    run, float64) and is an upper bound, within 2x, of the host peak of a study in chunks
    (tracemalloc sees NumPy's buffers)."""
    import tracemalloc

    from jaxftc import budget
    from jaxftc.detectors import store

    su, _ = noisy
    fields = ("glr", "llr", "C_ref", "nis")
    nb, H = su.ds.n_blocks, len(su.names)
    kept, returned = store.per_run_numbers(su, fields)
    assert kept == 3 * nb * H + nb + 5 and returned == 6 * nb * H + nb + 5
    proto = mc.Protocol(classes=("none",), templates=su.templates, onset=PROTO["onset"],
                        window=PROTO["window"], levels=np.full(len(su.prep.channels), np.inf))
    C = N_RUNS // 4
    store.run(su, proto, C, seed=11, chunk=C)  # compiled outside the measurement
    tracemalloc.start()
    try:
        res, ds, _ = store.run(su, proto, N_RUNS, seed=11, chunk=C)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert sum(ds[f].nbytes for f in fields) == 8 * N_RUNS * (3 * nb * H + nb)
    est = budget.study_estimate(N_RUNS, su.prep.spec.n_steps, kept, C, returned)["bytes"]
    assert est == 8 * (budget.STUDY_COPIES * N_RUNS * kept + 2 * C * returned)
    assert peak <= est <= 2 * peak, (peak, est)


def test_confusion_and_roc_summaries_on_known_statistics(noisy):
    """Synthetic statistics where hypothesis h is large exactly in the decision window of
    the runs of its class: every variant isolates all of them, every AUC is 1, and a
    statistic equal on both sides gives AUC 1/2."""
    su, _ = noisy
    classes = list(su.prep.classes)
    nb, H, n = su.ds.n_blocks, len(su.hyps), 10 * len(classes)
    rng = np.random.default_rng(0)
    code = np.arange(n) % len(classes)
    onset = rng.uniform(*PROTO["onset"], size=n)
    tk = np.arange(nb) * su.Ts
    X = rng.uniform(0.0, 1.0, size=(n, nb, H))
    a, b = PROTO["window"]
    for i in range(n):
        if classes[code[i]] != "none":
            X[i, (tk >= onset[i] + a) & (tk <= onset[i] + b + 1e-9), code[i]] += 10.0
    res = {"glr": X, "llr": X.copy(), "C_ref": np.ones((n, nb, H)), "ok": np.ones(n, bool),
           "onset": onset, "code": code}
    thr = {v: dict.fromkeys(su.names, 5.0) for v in S.VARIANTS}
    s = S.summarize_confusion(su, res, thr, **PROTO)
    for v in S.VARIANTS:
        assert s["variants"][v]["accuracy"] == 1.0, v
        for h in su.names:
            assert s["roc"][v][h]["auc"] == 1.0 and s["roc"][v][h]["n_detect"] == 10
    res["llr"] = np.ones((n, nb, H))  # ties everywhere
    r = S.roc_summary(su, res, window=PROTO["window"])
    assert all(r["llr_decision"][h]["auc"] == 0.5 for h in su.names)


def test_plant_without_current_gets_a_disturbance_state(noisy):
    """A loop without a current (q_w = 0, dc_nom = 0, like the arm): the filter's disturbance
    state gets NO_CURRENT's random walk and prior (else zero process noise: a gain decaying
    to zero); given values win; the AUV's own current is kept."""
    su, _ = noisy
    p, spec = su.prep.built.params, su.prep.spec
    z = np.zeros(3)
    p0 = dataclasses.replace(p, current=dataclasses.replace(p.current, q_w=jnp.asarray(z),
                                                            dc_nom=jnp.asarray(z)))
    ep = R.make_params(p0, spec)
    np.testing.assert_array_equal(ep.q_w, [settings.NO_CURRENT["q_w"]] * 3)
    np.testing.assert_array_equal(ep.dc_std0, [settings.NO_CURRENT["dc_abs0"]] * 3)
    ep2 = R.make_params(p0, spec, q_w=0.0, dc_abs0=1e-3)
    assert float(np.max(ep2.q_w)) == 0.0 and float(np.max(ep2.dc_std0)) == 1e-3
    np.testing.assert_array_equal(R.make_params(p, spec).q_w, p.current.q_w)


def test_noise_free_scenario_gets_the_model_error_floor(noisy):
    """A scenario without measurement noise (thesis-ch3): the filter's sigma is the stated
    floor (else its measurement covariance would be singular, refused); a given sigma wins;
    a noisy scenario keeps its own noise."""
    su, _ = noisy
    b = scenarios.build(scenarios.load("thesis-ch3"), decimate=0)
    assert not np.any(np.asarray(b.params.noise.sigma))
    ep = R.make_params(b.params, b.spec)
    np.testing.assert_array_equal(ep.sigma, [settings.DEFAULTS["sigma_floor"]] * 6)
    assert abs(settings.DEFAULTS["sigma_floor"] - 0.01 * np.sqrt(0.01 / 0.1)) < 1e-15
    np.testing.assert_array_equal(R.make_params(b.params, b.spec, sigma_floor=1e-4).sigma,
                                  [1e-4] * 6)
    np.testing.assert_array_equal(R.make_params(b.params, b.spec, sigma=0.2).sigma, [0.2] * 6)
    np.testing.assert_array_equal(su.ep.sigma, su.prep.built.params.noise.sigma)
    with pytest.raises(ValueError, match="covariance"):
        R.make_params(b.params, b.spec, sigma_floor=0.0)


def test_sequential_refuses_bad_arguments():
    from jaxftc.detectors import sequential as Q

    thr = {v: dict.fromkeys(("fa1", "fa2", "fa3", "fs"), 5.0) for v in S.VARIANTS}
    sc = scenarios.load("thesis-ch3")
    with pytest.raises(ValueError, match="stat must be one of"):
        Q.run(sc, thr, stat="cusum")
    with pytest.raises(ValueError, match="confirm must be >= 1"):
        Q.run(sc, thr, confirm=0)
    with pytest.raises(ValueError, match="no faults to isolate"):
        Q.run({**sc, "faults": []}, thr)


@pytest.mark.slow
def test_noise_free_thesis_faults_isolated_in_sequence():
    """thesis-ch3 (noise-free, four sequential faults) with the noisy study's detector (its
    hypotheses and current model) at the model-error floor, known-size LLR thresholds of 5
    (about the noisy study's 1 % whole-run ones): no statistic near a threshold before the
    first fault, each fault isolated as itself within 5 s, its size within 0.1 %."""
    from jaxftc.detectors import sequential as Q

    thr = {v: dict.fromkeys(("fa1", "fa2", "fa3", "fs"), 5.0) for v in S.VARIANTS}
    r = Q.run(scenarios.load("thesis-ch3"), thr,
              detector_from=scenarios.load("thesis-ch3-noise"))
    assert not r["alarm_before_first_fault"]
    assert max(max(m.values()) for m in r["margin_before_first_fault"].values()) < 1e-3
    for f in r["faults"]:
        assert f["isolated"], f
        assert 0 < f["delay_s"] < 5.0, f
        assert abs(f["size_estimate"] / f["magnitude"] - 1) < 1e-3, f
    assert [e["hypothesis"] for e in r["events"]] == ["fs", "fa1", "fa2", "fa3"]

