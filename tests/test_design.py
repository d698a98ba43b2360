"""Design tests: the printed thesis design (3.52)-(3.57), LMI designs checked by their defining
equations (residuals and eigenvalues), the structural infeasibility errors and scheme 2."""

from __future__ import annotations

import json
import warnings

import cvxpy as cp
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxftc  # noqa: F401  (enables float64)
from jaxftc.design import (
    THESIS_DS,
    THESIS_L0,
    THESIS_S0,
    Design,
    DesignError,
    DesignResult,
    DesignWarning,
    check_scheme2,
    decouple,
    design_report_text,
    from_matrices,
    repaired_thesis_design,
    repaired_thesis_S0,
    thesis_lmi_design,
    thesis_printed_design,
)
from jaxftc.design.lmi import solve_problem
from jaxftc.design.thesis import THESIS_S0_DS, THESIS_S1, THESIS_T, THESIS_TU

I6 = np.eye(6)
I3 = np.eye(3)


def e(i: int, n: int = 6) -> np.ndarray:
    """Unit vector, 1-indexed like the thesis' sensors."""
    return np.eye(n)[:, i - 1]


@pytest.fixture(scope="module")
def printed() -> DesignResult:
    return thesis_printed_design()


@pytest.fixture(scope="module")
def lmi_auv() -> DesignResult:
    return thesis_lmi_design()


@pytest.fixture(scope="module")
def lmi_auv_T3() -> DesignResult:
    return thesis_lmi_design(T3_des=I3)


@pytest.fixture(scope="module")
def repaired() -> DesignResult:
    return repaired_thesis_design()


# -- an independent oracle: the defining equations, recomputed from the design's arrays ------
def oracle_residuals(res: DesignResult) -> dict[str, float]:
    """Residuals and eigenvalue margins of every condition, straight from (2.4)-(3.10)."""
    d = {k: np.asarray(v) for k, v in vars(res.design).items()}
    n = d["S0"].shape[0]
    m = n // 2
    Cs = d["S0"] @ d["C_out"]
    CS01, CS02, CS03, C4 = Cs[:m, :m], Cs[:m, m:], Cs[m:, :m], Cs[m:, m:]
    T = np.block([[np.eye(m), np.zeros((m, m))], [d["T3"], np.eye(m)]])
    SCTi = d["S"] @ d["C_out"] @ np.linalg.inv(T)
    SDs = d["S"] @ d["Ds"]
    As2 = d["Aq4"] - d["L1"]
    return {
        "off_diag_SCTi": max(np.abs(SCTi[:m, m:]).max(), np.abs(SCTi[m:, :m]).max()),
        "C1_block": np.abs(SCTi[:m, :m] - d["C1"]).max(),
        "C4_block": np.abs(SCTi[m:, m:] - C4).max(),
        "SDs_bottom": np.abs(SDs[m:]).max(),
        "SDs_top": np.abs(SDs[:m] - d["Ds1"]).max(),
        "S_is_S1S0": np.abs(d["S"] - d["S1"] @ d["S0"]).max(),
        "T3_def": np.abs(C4 @ d["T3"] - CS03).max(),
        "C1_def": np.abs(d["C1"] - (CS01 - CS02 @ np.linalg.solve(C4, CS03))).max(),
        "L0_Ds1": np.abs(d["L0"] @ d["Ds1"]).max(),
        "Aq1_def": np.abs(d["Aq1"] - (-d["T3"] + d["L0"] @ d["C1"])).max(),
        "Aq2_def": np.abs(d["Aq2"] - (d["T3"] @ d["L0"] - d["L0"] @ d["C1"] @ d["L0"])).max(),
        "Aq4_def": np.abs(d["Aq4"] + d["C1"] @ d["L0"]).max(),
        "lyap": np.abs(As2.T @ d["P02"] + d["P02"] @ As2 + np.eye(m)).max(),
        "Aq1_maxre": np.linalg.eigvals(d["Aq1"]).real.max(),
        "As2_maxre": np.linalg.eigvals(As2).real.max(),
        "P02_mineig": np.linalg.eigvalsh(d["P02"]).min(),
    }


def assert_valid(res: DesignResult, tol: float = 1e-9) -> None:
    r = oracle_residuals(res)
    for key in (
        "off_diag_SCTi",
        "C1_block",
        "C4_block",
        "SDs_bottom",
        "SDs_top",
        "S_is_S1S0",
        "T3_def",
        "C1_def",
        "L0_Ds1",
        "Aq1_def",
        "Aq2_def",
        "Aq4_def",
        "lyap",
    ):
        assert r[key] <= tol, (key, r[key])
    assert r["Aq1_maxre"] < 0
    assert r["As2_maxre"] < 0
    assert r["P02_mineig"] > 0
    assert res.report.ok
    assert np.linalg.cond(np.asarray(res.design.S0)) < 1e3
    assert np.linalg.cond(np.asarray(res.design.C4)) < 1e3


# -- the printed design (3.52)-(3.57) ---------------------------------------------------------
def test_printed_design_matches_thesis(printed):
    M = printed.matrices()
    # (3.53)-(3.54): S0 C = S0, S0 Ds = [0 -1 1 0 0 0]'
    np.testing.assert_allclose(M["S0"] @ M["C_out"], THESIS_S0, atol=1e-15)
    np.testing.assert_allclose(M["S0"] @ M["Ds"], THESIS_S0_DS, atol=1e-12)
    # (3.55)-(3.56) are printed with 4 decimals: half a unit of the last digit, 5e-5
    np.testing.assert_allclose(M["S1"], THESIS_S1, rtol=0, atol=5e-5)
    np.testing.assert_allclose(M["T"], THESIS_T, rtol=0, atol=5e-5)
    # (3.57): L0 is given, Tu built from it
    np.testing.assert_allclose(M["Tu"], THESIS_TU, atol=0)
    # S0 is printed with 2 decimals: half a unit of its last digit, the structural tolerance
    assert printed.info["tol"] == 0.5 * 10.0 ** -2
    assert_valid(printed, tol=1e-12)  # the printed numbers are mutually consistent to rounding


def test_printed_design_eigenvalues(printed):
    M = printed.matrices()
    ev_Aq1 = np.sort(np.linalg.eigvals(M["Aq1"]).real)
    ev_Aq4 = np.sort(np.linalg.eigvals(M["Aq4"]).real)
    ev_T3 = np.sort(np.linalg.eigvals(M["T3"]).real)
    np.testing.assert_allclose(ev_Aq1, [-14.6, -7.26, -1.0], atol=5e-3)
    np.testing.assert_allclose(ev_Aq4, [0.0, 7.26, 14.8], atol=3e-2)
    np.testing.assert_allclose(ev_T3, [-0.175, 0.0, 1.0], atol=5e-4)
    # the eigenvalue -1 of Aq1 is fixed by Ds (T3 e2 = e2) and 0 of Aq4 by Aq4 Ds1 = 0
    np.testing.assert_allclose(M["Aq4"] @ M["Ds1"], 0, atol=1e-12)
    # default L1 = Aq4 + 0.1 I  =>  P02 = I / (2 * 0.1) [reference §3]
    np.testing.assert_allclose(M["P02"], 5.0 * I3, atol=1e-12)
    assert any("-T3 is not Hurwitz" in w for w in printed.warnings)


def test_printed_design_check_table(printed):
    rep = printed.report
    names = {"S_C_Tinv", "S_Ds", "Ds1_rank", "L0_Ds1", "Aq1_hurwitz", "As2_hurwitz"}
    names |= {"P02_posdef", "P02_lyapunov", "cond_S0", "cond_C4"}
    assert set(rep.as_dict()) == names
    for k, c in rep.as_dict().items():
        assert c["ok"] and c["margin"] > 0, k
    np.testing.assert_allclose(rep["Aq1_hurwitz"].value, -1.0, atol=1e-3)
    table = rep.table()
    assert "Aq1_hurwitz" in table and "NO" not in table


def test_given_L0_violating_L0_Ds1_raises():
    L0 = THESIS_L0.copy()
    L0[1, 1] += 0.5  # L0 Ds1 = -L0[:, 1] + L0[:, 2] != 0
    with pytest.raises(DesignError, match="L0_Ds1") as info:
        from_matrices(I6, THESIS_DS, THESIS_S0, L0)
    assert info.value.condition == "L0_Ds1"
    assert not info.value.report["L0_Ds1"].ok


def test_bad_L1_raises_naming_As2():
    with pytest.raises(DesignError, match="As2_hurwitz"):
        from_matrices(I6, THESIS_DS, THESIS_S0, THESIS_L0, L1=np.zeros((3, 3)))


def test_cond_bound_raises():
    with pytest.raises(DesignError, match="cond_S0"):
        from_matrices(I6, THESIS_DS, THESIS_S0, THESIS_L0, cond_max=2.0)


def test_non_decoupling_S0_raises():
    with pytest.raises(DesignError, match="S_Ds"):
        from_matrices(I6, THESIS_DS, I6 + 0.1 * np.ones((6, 6)), None)


# -- LMI designs ------------------------------------------------------------------------------
def test_lmi_design_auv_passes_every_check(lmi_auv):
    assert_valid(lmi_auv)
    d = {k: np.asarray(v) for k, v in vars(lmi_auv.design).items()}
    # the S0 LMI (2.29)-(2.30) itself, by eigenvalues
    Cs = d["S0"] @ d["C_out"]
    alpha = lmi_auv.info["S0_lmi"]["alpha"]
    assert np.linalg.eigvalsh(Cs + Cs.T).min() >= alpha * (1 - 1e-6)
    assert np.linalg.eigvalsh(d["C4"] + d["C4"].T).min() > 0
    # the L0 LMI (2.32): Aq1 decays at least at the requested rate
    decay = lmi_auv.info["L0_lmi"]["decay"]
    assert np.linalg.eigvals(d["Aq1"]).real.max() <= -decay
    assert lmi_auv.info["S0_lmi"]["status"] == "optimal"
    assert lmi_auv.info["L0_lmi"]["status"] == "optimal"


def test_lmi_design_auv_with_T3_identity(lmi_auv_T3):
    assert_valid(lmi_auv_T3)
    np.testing.assert_allclose(np.asarray(lmi_auv_T3.design.T3), I3, rtol=0, atol=1e-9)
    assert not lmi_auv_T3.warnings


def test_repaired_thesis_design(repaired):
    S0 = repaired_thesis_S0()
    assert np.count_nonzero(S0 != THESIS_S0) == 2
    np.testing.assert_allclose(S0 @ THESIS_DS, THESIS_S0_DS, atol=1e-12)
    np.testing.assert_allclose(np.asarray(repaired.design.T3), I3, rtol=0, atol=1e-9)
    assert_valid(repaired)


def test_design_is_float64_pytree(lmi_auv):
    d = lmi_auv.design
    assert isinstance(d, Design)
    leaves = jax.tree_util.tree_leaves(d)
    assert len(leaves) == 18
    assert all(leaf.dtype == jnp.float64 for leaf in leaves)
    out = jax.jit(lambda dd: dd.Aq1 @ dd.C4_inv)(d)
    np.testing.assert_allclose(out, np.asarray(d.Aq1) @ np.asarray(d.C4_inv), atol=1e-14)
    np.testing.assert_allclose(np.asarray(d.Ds1_pinv) @ np.asarray(d.Ds1), [[1.0]], atol=1e-12)


def test_json_and_text(lmi_auv_T3):
    data = json.loads(lmi_auv_T3.dumps())
    assert data == json.loads(json.dumps(lmi_auv_T3.to_json()))
    assert np.asarray(data["matrices"]["S0"]).shape == (6, 6)
    assert np.asarray(data["matrices"]["Tu"]).shape == (6, 6)
    assert set(data["checks"]["Aq1_hurwitz"]) == {"ok", "value", "margin"}
    assert all(c["ok"] for c in data["checks"].values())
    assert data["warnings"] == []
    assert data["info"]["S0_lmi"]["status"] == "optimal"
    text = design_report_text(lmi_auv_T3)
    assert "S0 (6 x 6)" in text and "cond_C4" in text and "eig(Aq1)" in text


# -- structural infeasibility -----------------------------------------------------------------
MSG_V5 = "ties velocity sensor 5 to no position sensor: decoupling is infeasible with C_out = I"


@pytest.mark.parametrize(
    "Ds",
    [np.c_[e(2), e(5)], e(5), np.c_[e(2), e(5) - e(2)]],
    ids=["[e2,e5]", "e5", "[e2,e5-e2]"],
)
def test_velocity_only_direction_is_infeasible(Ds):
    with pytest.raises(DesignError, match=MSG_V5) as info:
        decouple(I6, Ds, 3)
    assert info.value.condition == "decoupling_feasible"


def test_same_sign_direction_fixes_unstable_mode():
    # Ds_bottom = +Ds_top: -T3 has the eigenvalue +1 on Ds_top for every S0, L0
    with pytest.raises(DesignError, match=r"fixes the eigenvalue\(s\) \[1\] of Aq1"):
        decouple(I6, e(2) + e(5), 3)


def test_incompatible_T3_des_raises():
    with pytest.raises(DesignError, match="T3_des is incompatible with Ds"):
        decouple(I6, THESIS_DS, 3, T3_des=2 * I3)


def test_fixed_Ds1_with_wrong_sign_raises():
    with pytest.raises(DesignError, match="flip its sign"):
        decouple(I6, THESIS_DS, 3, Ds1=[0.0, 1.0, -1.0])
    res = decouple(I6, THESIS_DS, 3, Ds1=[0.0, -1.0, 1.0])  # the printed Ds1 (3.54)
    np.testing.assert_allclose(np.asarray(res.design.Ds1).ravel(), [0, -1, 1], atol=1e-12)
    assert_valid(res)


def test_bad_inputs_raise_value_errors():
    with pytest.raises(ValueError, match="rank deficient"):
        decouple(I6, np.c_[e(2) - e(5), 2 * (e(2) - e(5))], 3)
    with pytest.raises(ValueError, match="C_out is singular"):
        decouple(np.diag([1.0, 1, 1, 1, 1, 0]), THESIS_DS, 3)
    with pytest.raises(ValueError, match="must be square"):
        decouple(np.ones((6, 5)), THESIS_DS, 3)
    with pytest.raises(ValueError, match="n = 2m"):
        decouple(I6, THESIS_DS, 2)
    with pytest.raises(ValueError, match=r"Ds must be \(n, p\)"):
        decouple(I6, np.ones((5, 1)), 3)
    with pytest.raises(ValueError, match="at most n - m = 3"):
        decouple(I6, np.eye(6)[:, :4], 3)
    with pytest.raises(ValueError, match=r"L0 must be \(m, n-m\)"):
        from_matrices(I6, THESIS_DS, THESIS_S0, np.zeros((2, 3)))


def test_solver_status_is_surfaced():
    x = cp.Variable()
    with pytest.raises(DesignError, match="infeasible") as info:
        solve_problem(cp.Problem(cp.Minimize(x), [x >= 1, x <= 0]), "toy LMI")
    assert info.value.status == "infeasible"
    with pytest.raises(DesignError, match="decay"):
        decouple(I6, THESIS_DS, 3, decay=1.5)  # the fixed mode -1 caps the decay rate at 1


# -- scheme 2 ---------------------------------------------------------------------------------
def test_scheme2_refuses_printed_design(printed):
    with pytest.raises(DesignError, match="scheme 2 needs -T3 Hurwitz") as info:
        check_scheme2(printed, I3, I3)
    assert "0.175" in str(info.value)
    assert "T3_des=I" in str(info.value)
    with pytest.warns(DesignWarning) as rec:
        out = check_scheme2(printed, I3, I3, allow_unstable_T3=True)
    messages = [str(w.message) for w in rec]
    assert any("0.175" in msg and "allow_unstable_T3" in msg for msg in messages)
    assert any("KYP (4.26)-(4.27) fails" in msg for msg in messages)
    assert not out.kyp_holds and out.kyp_margin < -0.1


@pytest.mark.parametrize("which", ["repaired", "lmi_auv_T3"])
def test_scheme2_kyp_holds_with_K1_above_T3(which, request):
    res = request.getfixturevalue(which)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = check_scheme2(res, I3, 1.5 * I3)
    assert out.kyp_holds and out.report.ok and out.kyp_margin > 0.1
    # the KYP matrix by its defining equations (4.26)-(4.27)
    P, Ah = out.P, out.Ah
    B = np.vstack([np.zeros((3, 3)), I3])
    Ch = np.hstack([np.zeros((3, 3)), np.asarray(res.design.C4)])
    np.testing.assert_allclose(P @ B, Ch.T, atol=1e-7)
    assert np.linalg.eigvalsh(P).min() > 0
    assert np.linalg.eigvalsh(Ah.T @ P + P @ Ah).max() < -0.1


def test_scheme2_K1_identity_is_marginal(repaired):
    with pytest.warns(DesignWarning, match="only marginal"):
        out = check_scheme2(repaired, I3, I3)
    assert not out.kyp_holds
    assert abs(out.kyp_margin) < 1e-6


# -- beyond the AUV: the 2-link manipulator ---------------------------------------------------
def test_two_link_manipulator_design():
    I4 = np.eye(4)
    Ds = np.array([1.0, 0.0, -1.0, 0.0])  # joint-1 velocity sensor tied to joint-1 position
    res = decouple(I4, Ds, 2)
    assert_valid(res)
    res_T3 = decouple(I4, Ds, 2, T3_des=np.eye(2))
    assert_valid(res_T3)
    np.testing.assert_allclose(np.asarray(res_T3.design.T3), np.eye(2), atol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_scheme2(res_T3, 1.0, 1.5).kyp_holds
    with pytest.raises(DesignError, match="ties velocity sensor 3 to no position sensor"):
        decouple(I4, np.eye(4)[:, 2], 2)
