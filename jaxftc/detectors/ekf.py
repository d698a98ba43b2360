"""Extended Kalman filter on the model plant with the ocean current as an augmented state.

State ``s = [q; q'; dc]`` (``3m``): positions, velocities and the unknown current force (earth
frame, a random walk ``dc' = w``, ``E[w w^T] = diag(q_w)``). The model is the observers'
``model`` plant (never the true one):

    q'' = M(q)^-1 (u + dc - C q' - D q' - G)        (current mapping "force")
    q'' = M(q)^-1 (u - C q' - D q' - G) + dc        (mapping "acceleration")

with ``u`` the commanded input averaged over the noise hold (the detector's input), one RK4
step (or ``substeps``) per hold ``Ts`` for the prediction, Jacobians by ``jax.jacfwd``. The
measurement is the sampled sensor ``y_k = C_out [q; q'] + v_k``, ``v_k ~ N(0, R)``,
``R = diag(sigma^2)`` (the zero-order-held noise: one independent draw per hold). The process
noise of a hold is the trapezoidal discretisation ``Q = Ts/2 (F Qc F^T + Qc)`` of
``Qc = diag(0, q_v, q_w)``. The update uses the Joseph form.

Everything is a pure function of arrays (jit, vmap, scan).
"""

from __future__ import annotations

import dataclasses

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
from jax import Array  # noqa: E402

from jaxftc._pytree import pytree_dataclass  # noqa: E402
from jaxftc.disturbances import plant_acceleration  # noqa: E402
from jaxftc.plants.base import ELPlant  # noqa: E402


@dataclasses.dataclass(frozen=True)
class EKFConfig:
    """Static structure of the filter.

    Attributes:
        Ts: sample (hold) time (s). substeps: RK4 steps per hold in the prediction.
        force: current mapping "force" (True) or "acceleration" (False).
    """

    Ts: float
    substeps: int = 1
    force: bool = True

    def __post_init__(self):
        if not self.Ts > 0:
            raise ValueError(f"Ts must be > 0 s, got {self.Ts}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")


@pytree_dataclass
class EKFParams:
    """Numbers of the filter (may be batched).

    Attributes:
        model: the model plant (m coordinates). C_out: (n, n) output matrix, n = 2m.
        sigma: (n,) measurement-noise standard deviation per output (units of y).
        q_w: (m,) current random-walk intensity (N^2/s). q_v: (m,) extra velocity process
            noise intensity ((m/s^2)^2 s), model error; 0 by default.
        dc_nom: (m,) initial current estimate (N). dc_std0: (m,) its standard deviation (N).
    """

    model: ELPlant
    C_out: Array
    sigma: Array
    q_w: Array
    q_v: Array
    dc_nom: Array
    dc_std0: Array


def check_params(ep: EKFParams) -> None:
    """Refuse negative or non-finite covariances (concrete arrays only)."""
    import numpy as np

    for name in ("sigma", "q_w", "q_v", "dc_std0"):
        v = np.asarray(getattr(ep, name))
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"EKF {name} must be finite and >= 0 (a covariance), got "
                             f"{v.tolist()}")
    if not np.all(np.asarray(ep.sigma) > 0):
        raise ValueError(f"EKF sigma must be > 0 on every output (the measurement covariance "
                         f"must be positive definite), got {np.asarray(ep.sigma).tolist()}")


def rhs(model: ELPlant, s: Array, u: Array, force: bool) -> Array:
    """``ds/dt`` (3m,) of the augmented model at state ``s`` (3m,) and input ``u`` (m,) (N)."""
    m = model.m
    q, qd, dc = s[:m], s[m:2 * m], s[2 * m:]
    qdd = plant_acceleration("force" if force else "acceleration",
                             lambda f: model.qddot(q, qd, f), u, dc)  # [1.25]
    return jnp.concatenate([qd, qdd, jnp.zeros_like(dc)])


def discrete_step(model: ELPlant, cfg: EKFConfig, s: Array, u: Array) -> Array:
    """State after one hold ``Ts`` under the held input ``u``: RK4 with ``cfg.substeps``."""
    h = cfg.Ts / cfg.substeps

    def one(x, _):
        k1 = rhs(model, x, u, cfg.force)
        k2 = rhs(model, x + 0.5 * h * k1, u, cfg.force)
        k3 = rhs(model, x + 0.5 * h * k2, u, cfg.force)
        k4 = rhs(model, x + h * k3, u, cfg.force)
        return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4), None

    s, _ = jax.lax.scan(one, s, None, length=cfg.substeps)
    return s


def jacobians(model: ELPlant, cfg: EKFConfig, s: Array, u: Array) -> tuple[Array, Array, Array]:
    """``(s_next, F, Gu)``: the prediction (3m,), ``F = d s_next / d s`` (3m, 3m) and
    ``Gu = d s_next / d u`` (3m, m) (the effect of a constant extra force over one hold)."""
    f = lambda x, v: discrete_step(model, cfg, x, v)  # noqa: E731
    s_next = f(s, u)
    F, Gu = jax.jacfwd(f, argnums=(0, 1))(s, u)
    return s_next, F, Gu


def output_matrix(ep: EKFParams) -> Array:
    """``H = [C_out, 0]`` (n, 3m)."""
    n = ep.C_out.shape[0]
    m = ep.model.m
    return jnp.concatenate([ep.C_out, jnp.zeros((n, m), ep.C_out.dtype)], axis=1)


def process_noise(ep: EKFParams, cfg: EKFConfig, F: Array) -> Array:
    """Discrete process noise (3m, 3m) of one hold: ``Ts/2 (F Qc F^T + Qc)``."""
    m = ep.model.m
    qc = jnp.concatenate([jnp.zeros(m, F.dtype), ep.q_v, ep.q_w])
    Qc = jnp.diag(qc)
    Q = 0.5 * cfg.Ts * (F @ Qc @ F.T + Qc)
    return 0.5 * (Q + Q.T)


def initial(ep: EKFParams, y0: Array) -> tuple[Array, Array]:
    """``(s0, P0)`` from the first sample ``y0`` (n,): ``[C_out^-1 y0; dc_nom]`` and
    ``blockdiag(C^-1 R C^-T, diag(dc_std0^2))``."""
    Ci = jnp.linalg.inv(ep.C_out)
    x0 = Ci @ y0
    Px = Ci @ jnp.diag(ep.sigma ** 2) @ Ci.T
    m = ep.model.m
    P0 = jnp.zeros((3 * m, 3 * m), y0.dtype)
    P0 = P0.at[:2 * m, :2 * m].set(Px).at[2 * m:, 2 * m:].set(jnp.diag(ep.dc_std0 ** 2))
    return jnp.concatenate([x0, ep.dc_nom.astype(y0.dtype)]), P0


def update(ep: EKFParams, s: Array, P: Array, y: Array) -> dict:
    """Measurement update with the sample ``y`` (n,).

    Returns ``{"s", "P"}`` (posterior), ``"innov"`` (n,) ``y - H s``, ``"S"`` (n, n) its
    covariance, ``"Sinv"``, ``"K"`` (3m, n) the gain and ``"nis"`` ``innov^T S^-1 innov``."""
    H = output_matrix(ep)
    R = jnp.diag(ep.sigma ** 2)
    innov = y - H @ s
    S = H @ P @ H.T + R
    S = 0.5 * (S + S.T)
    Sinv = jnp.linalg.inv(S)
    Sinv = 0.5 * (Sinv + Sinv.T)
    K = P @ H.T @ Sinv
    IKH = jnp.eye(P.shape[0], dtype=P.dtype) - K @ H
    Pn = IKH @ P @ IKH.T + K @ R @ K.T
    return {"s": s + K @ innov, "P": 0.5 * (Pn + Pn.T), "innov": innov, "S": S, "Sinv": Sinv,
            "K": K, "nis": innov @ Sinv @ innov}


def predict(ep: EKFParams, cfg: EKFConfig, s: Array, P: Array, u: Array) -> dict:
    """Time update over one hold with the averaged input ``u`` (m,).

    Returns ``{"s", "P"}`` (prior at the next sample), ``"F"`` (3m, 3m), ``"Gu"`` (3m, m)."""
    s_next, F, Gu = jacobians(ep.model, cfg, s, u)
    Pn = F @ P @ F.T + process_noise(ep, cfg, F)
    return {"s": s_next, "P": 0.5 * (Pn + Pn.T), "F": F, "Gu": Gu}
