"""The vectorisable sine and cosine (jaxftc.trig): accuracy against NumPy over the stated range,
special values, the error growth beyond the range, the derivative, and no libm call in the
compiled program."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxftc
from jaxftc import trig

_F = jax.jit(trig.sincos)


def _max_ulp(x: np.ndarray) -> tuple[float, float]:
    s, c = (np.asarray(v) for v in _F(x))
    return float(trig.ulp_error(s, np.sin(x)).max()), float(trig.ulp_error(c, np.cos(x)).max())


def test_within_one_ulp_over_the_range():
    """<= 1 ulp from NumPy (glibc) over 1.5e7 float64 points spanning |x| <= RANGE: 1.2e7
    uniform on four scales up to 1e6 rad (chunks of 1e6 points), 3e6 at, next to and within
    1e-6 of a multiple of pi/2 (where the reduction cancels most)."""
    rng = np.random.default_rng(26)
    worst = [0.0, 0.0]
    for hi in (1.0, 50.0, 1e5, trig.RANGE):
        for _ in range(6 if hi == trig.RANGE else 2):
            w = _max_ulp(rng.uniform(-hi, hi, 1_000_000))
            worst = [max(a, b) for a, b in zip(worst, w, strict=True)]
    k = rng.integers(-600_000, 600_000, 1_000_000)
    near = k * (np.pi / 2) + rng.uniform(-1e-6, 1e-6, k.size)
    w = _max_ulp(np.concatenate([near, k * (np.pi / 2), np.nextafter(k * (np.pi / 2), 0)]))
    worst = [max(a, b) for a, b in zip(worst, w, strict=True)]
    assert worst[0] <= 1.0 and worst[1] <= 1.0, worst


def test_float32():
    """float32 in, float32 out, <= 1 ulp from NumPy's float32 sin/cos."""
    x = np.random.default_rng(1).uniform(-1e5, 1e5, 1_000_000).astype(np.float32)
    s, c = trig.sincos(x)
    assert s.dtype == c.dtype == jnp.float32
    assert trig.ulp_error(np.asarray(s), np.sin(x)).max() <= 1.0
    assert trig.ulp_error(np.asarray(c), np.cos(x)).max() <= 1.0


def test_special_values():
    """sin(+-0) = +-0 and cos(+-0) = 1 exactly, tiny x: sin x = x; NaN for +-inf and NaN;
    exact at the float64 nearest pi/2 quadrant points NumPy agrees on."""
    x = np.array([0.0, -0.0, 5e-324, -1e-300, 1e-20, np.inf, -np.inf, np.nan])
    s, c = (np.asarray(v) for v in trig.sincos(x))
    np.testing.assert_array_equal(s[:5], x[:5])
    assert list(np.signbit(s[:2])) == [False, True]
    np.testing.assert_array_equal(c[:5], 1.0)
    assert np.isnan(s[5:]).all() and np.isnan(c[5:]).all()
    y = np.array([np.pi / 2, np.pi, 1.5 * np.pi, 2 * np.pi, -np.pi / 4, np.pi / 4])
    s, c = (np.asarray(v) for v in trig.sincos(y))
    np.testing.assert_array_equal(s, np.sin(y))
    np.testing.assert_array_equal(c, np.cos(y))
    assert float(trig.sin(1.0)) == np.sin(1.0) and float(trig.cos(2)) == np.cos(2.0)


def test_error_growth_beyond_the_range():
    """Beyond RANGE the products n P1 stop being exact: the error stays within |x| 2^-52
    (absolute; with FMA contraction, the default on x86-64, it stays near 1 ulp far longer)."""
    rng = np.random.default_rng(2)
    for lo in (trig.RANGE, 1e8, 1e12):
        x = rng.uniform(lo, 10 * lo, 200_000)
        s, c = (np.asarray(v) for v in _F(x))
        assert np.abs(s - np.sin(x)).max() <= 10 * lo * 2.0**-52
        assert np.abs(c - np.cos(x)).max() <= 10 * lo * 2.0**-52


def test_derivative_is_its_own():
    """d sin = cos, d cos = -sin (the custom JVP), to second order, under vmap; the gradient of
    a function of both matches central differences."""
    x = jnp.linspace(-7.0, 7.0, 101)
    ds = jax.vmap(jax.grad(trig.sin))(x)
    dc = jax.vmap(jax.grad(trig.cos))(x)
    s, c = trig.sincos(x)
    np.testing.assert_array_equal(ds, c)
    np.testing.assert_array_equal(dc, -s)
    np.testing.assert_array_equal(jax.vmap(jax.grad(jax.grad(trig.sin)))(x), -s)
    f = lambda v: trig.sin(3 * v) * trig.cos(v) ** 2  # noqa: E731
    h = 1e-6
    fd = (jax.vmap(f)(x + h) - jax.vmap(f)(x - h)) / (2 * h)
    np.testing.assert_allclose(jax.vmap(jax.grad(f))(x), fd, rtol=1e-7, atol=1e-8)


def test_no_libm_call_in_the_compiled_program():
    """The compiled program of a batched sincos has no sine/cosine op and no call out."""
    txt = jax.jit(trig.sincos).lower(jnp.zeros((4, 1000))).compile().as_text()
    assert not re.search(r"\b(sine|cosine|custom-call)\(", txt), txt[:2000]
    ref = jax.jit(lambda v: (jnp.sin(v), jnp.cos(v))).lower(jnp.zeros((4, 1000))).compile()
    assert re.search(r"\b(sine|cosine)\(", ref.as_text())  # the guard sees libm ops


def test_exported_lazily():
    """``jaxftc.sin/cos/sincos`` are these; ``import jaxftc`` alone does not import JAX."""
    from onehome import definitions

    v = np.linspace(-40.0, 40.0, 1001)
    s, c = jaxftc.sincos(jnp.asarray(v))
    np.testing.assert_allclose(np.asarray(s), np.sin(v), rtol=0, atol=4e-16 * 40)
    np.testing.assert_allclose(np.asarray(c), np.cos(v), rtol=0, atol=4e-16 * 40)
    np.testing.assert_allclose(np.asarray(jaxftc.sin(jnp.asarray(v))), np.sin(v), atol=2e-14)
    np.testing.assert_allclose(np.asarray(jaxftc.cos(jnp.asarray(v))), np.cos(v), atol=2e-14)
    assert [definitions(n) for n in ("sincos", "sin", "cos")] == [["trig.py"]] * 3
    code = "import sys, jaxftc; print('jax' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=os.environ, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", (r.stdout, r.stderr)
    with pytest.raises(AttributeError, match="no_such_name"):
        jaxftc.no_such_name  # noqa: B018


@pytest.mark.slow  # a subprocess compiling without FMA; run with -m slow
def test_within_one_ulp_without_fma():
    """The stated range does not rest on FMA contraction: with ``--xla_cpu_max_isa=AVX`` (no
    fused multiply-add) still <= 1 ulp over |x| <= RANGE and at the multiples of pi/2."""
    code = ("import numpy as np, jax, jaxftc; from jaxftc import trig\n"
            "f = jax.jit(trig.sincos); rng = np.random.default_rng(7); w = 0.0\n"
            "k = rng.integers(-600000, 600000, 500000)\n"
            "for x in [rng.uniform(-h, h, 1000000) for h in (1.0, 1e3, trig.RANGE)] + "
            "[k * (np.pi / 2) + rng.uniform(-1e-6, 1e-6, k.size)]:\n"
            "    s, c = (np.asarray(v) for v in f(x))\n"
            "    w = max(w, trig.ulp_error(s, np.sin(x)).max(), trig.ulp_error(c, np.cos(x)).max())\n"
            "print(w)")
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_max_isa=AVX", "JAXFTC_COMPILE_CACHE": "off"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert float(r.stdout.split()[-1]) <= 1.0, r.stdout
