"""``benchmarks/profile_step.py`` counts what it claims: the ops of a loop body weighted by its
trip count and elements, one branch of a conditional, kernels per step; and on the thresholds
block program the closed-loop step and the draws in the measured proportions."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("_jaxftc_profile_step",
                                                  ROOT / "benchmarks" / "profile_step.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


PS = _load()


def test_count_ops_of_a_known_loop():
    """10 steps of ``x * 2 + 1`` on (64,) with a ``cond`` whose taken (true) branch adds
    ``x / 3`` (2 ops) and whose false branch has 3: 4 float ops per element and step, the
    sum after the loop a small fraction (once, not per step)."""

    def f(x, t):
        def body(i, x):
            y = x * 2.0 + 1.0
            return jax.lax.cond(t > -1.0, lambda y: y + y / 3.0, lambda y: y * 5.0 - 7.0 * y, y)

        x = jax.lax.fori_loop(0, 10, body, x)
        return x, jnp.sum(x)

    txt = jax.jit(f).lower(jnp.ones(64), 0.0).compile().as_text()
    c = PS.count_ops(txt, batch=64, steps_per_block=10)
    float_ops = sum(v for k, v in c["by_opcode"].items() if k.endswith("(f64)")
                    and not k.startswith("reduce"))
    assert float_ops == pytest.approx(4.0, abs=0.05), c["by_opcode"]
    assert c["ops_per_realisation_step"] < 4.2, c["by_opcode"]
    assert 1 <= c["kernels_per_step"] <= 3, c


@pytest.mark.slow
def test_thresholds_program_proportions():
    """The thresholds block program: 8000-9500 ops per realisation-step (8881 measured with
    JAX 0.10.2), the closed-loop step 80-92 %, the random draws 8-14 %, no libm call."""
    txt, cost = PS.block_program(16)
    c = PS.count_ops(txt, 16, 100)
    assert 8000 <= c["ops_per_realisation_step"] <= 9500, c["ops_per_realisation_step"]
    step = sum(v["fraction"] for k, v in c["by_origin"].items() if k.startswith("closed-loop"))
    draws = sum(v["fraction"] for k, v in c["by_origin"].items() if k.startswith("random"))
    assert 0.80 <= step <= 0.92 and 0.08 <= draws <= 0.14, c["by_origin"]
    assert "custom-call" not in txt and cost["flops"] > 0
