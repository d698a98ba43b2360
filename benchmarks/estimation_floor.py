"""The estimation floor of the fault-free tracking error at the thesis' noise (issue 30,
``docs/active.md``): the steady-state Kalman filter of the AUV's linear model.

Any law's tracking error ``e = q - q_d`` is at least the error of the best estimate of ``q``
from the measurements: ``E|q - q_d|^2 = E|q - q_hat|^2 + E|q_hat - q_d|^2`` for the
conditional mean ``q_hat`` (``q_d`` is known), so the filtering error's mean square bounds
the tracking error's from below, whatever the law. For a linear-Gaussian model the
conditional mean is the Kalman filter's. The model here: the AUV of (3.49)-(3.50) in the
earth frame at the trajectory's constant heading ``psi = pi/6`` (``M_e = R M R^T``,
``D_e = R N R^T``; the Coriolis term, which couples through the velocity, left out), the
state ``[q, q', dc]`` with the current ``dc`` a random walk of intensity ``current.q_w``
(the filter's yaw intensity ``q_yaw`` added), every position and velocity measured at
``Ts = 0.1 s`` with variance ``psd / Ts``. The standard deviation is the one averaged over a
hold (the loop runs between the samples on the prediction). The numbers are an approximate
floor (linearised, Coriolis left out), not a proof::

    python benchmarks/estimation_floor.py
"""

from __future__ import annotations

import json

import numpy as np
import scipy.linalg as sl


def hold_averaged_std(q_yaw: float = 0.0, psd: float = 0.01, Ts: float = 0.1,
                      q_w=(1e-3, 1e-3), psi: float = np.pi / 6, n_avg: int = 20) -> np.ndarray:
    """(3,) the steady-state filter's standard deviation of ``x, y, psi`` (m, m, rad),
    averaged over a hold."""
    from jaxftc.plants.auv import MV_THESIS, NV_THESIS

    c, s = np.cos(psi), np.sin(psi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    Mi = np.linalg.inv(R @ MV_THESIS @ R.T)
    De = R @ NV_THESIS @ R.T
    n = 9
    A = np.zeros((n, n))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 3:6] = -Mi @ De
    A[3:6, 6:9] = Mi
    Qc = np.zeros((n, n))
    Qc[6:9, 6:9] = np.diag([*q_w, q_yaw])

    def disc(t):  # Van Loan: the transition and the process noise over t
        Mb = np.zeros((2 * n, 2 * n))
        Mb[:n, :n], Mb[:n, n:], Mb[n:, n:] = -A, Qc, A.T
        E = sl.expm(Mb * t)
        Ad = E[n:, n:].T
        return Ad, Ad @ E[:n, n:]

    Ad, Qd = disc(Ts)
    C = np.zeros((6, n))
    C[:, :6] = np.eye(6)
    Rm = psd / Ts * np.eye(6)
    P = sl.solve_discrete_are(Ad.T, C.T, Qd + 1e-30 * np.eye(n), Rm)
    Pp = P - P @ C.T @ np.linalg.solve(C @ P @ C.T + Rm, C @ P)
    var = np.zeros(n)
    for t in np.arange(n_avg) * Ts / n_avg:
        At, Qt = disc(t)
        var += np.diag(At @ Pp @ At.T + Qt) / n_avg
    return np.sqrt(var[:3])


def floor() -> dict:
    """The floor at the thesis' noise for the filter's yaw intensities 0 (the true model) and
    1e-6 (the filter of ``thesis-ch3-noise-active-yaw``; its psi figure is that filter's own
    stated uncertainty, larger than its actual error, as the true plant has no yaw walk)."""
    out = {"what": "steady-state Kalman filter of the linear AUV model at psi = pi/6 "
                   "(Coriolis left out), hold-averaged standard deviation of x, y, psi; "
                   "combined = sqrt of the sum of squares (benchmarks/estimation_floor.py)",
           "psd": 0.01}
    for q in (0.0, 1e-6):
        sd = hold_averaged_std(q)
        out[f"q_yaw_{q:g}"] = {"std": [float(v) for v in sd],
                               "combined": float(np.sqrt(np.sum(sd ** 2)))}
    return out


if __name__ == "__main__":
    print(json.dumps(floor(), indent=1))
