"""The optax loop: :func:`tune`."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxftc.tuning.constraints import _plain, canonical
from jaxftc.tuning.problem import Problem, choose_mode

#: seed offset of the held-out realisations (train: seed, held-out: seed + this)
HELDOUT_SEED_OFFSET = 1_000_003


def tune(prob: Problem, *, steps: int = 12, batch: int = 4, heldout: int | None = None,
         seed: int = 0, lr: float = 0.1, clip: float = 1.0, mode: str = "auto",
         u0: Mapping[str, jax.Array] | None = None,
         progress: Callable[[dict], None] | None = None) -> dict:
    """Minimise the loss with optax Adam (learning rate ``lr`` in the unconstrained space)
    after clipping the gradient of ``loss / loss_before`` to global norm ``clip``; steps with
    a non-finite gradient are skipped (``optax.apply_if_finite``).

    Training realisations: ``fold_in(key(seed), i)``, ``i < batch`` (fixed over the steps);
    held-out: ``fold_in(key(seed + HELDOUT_SEED_OFFSET), i)``, ``i < heldout`` (default
    ``batch``). Returns the best training iterate (lowest training loss, the final point
    included) with the path: ``{"params_before", "params_after", "loss_before", "loss_after",
    "heldout_before", "heldout_after", "components": {"train_before", "train_after",
    "heldout_before", "heldout_after"}, "history": [...], "mode", ...}``.
    """
    import optax

    from jaxftc import inputs

    # the command line's checks (jaxftc.inputs), with the argument named
    inputs.count(steps, "steps", minimum=0)
    inputs.count(batch, "batch")
    if heldout is not None:
        inputs.count(heldout, "heldout", minimum=0)
    inputs.seed(seed, "seed")
    inputs.positive(lr, "lr", allow_none=False)
    inputs.positive(clip, "clip", allow_none=False)
    heldout = batch if heldout is None else heldout
    t0 = time.perf_counter()
    train_keys = prob.keys(seed, batch)
    held_keys = prob.keys(seed + HELDOUT_SEED_OFFSET, heldout)
    u = prob.u0() if u0 is None else canonical(u0)
    mode = choose_mode(mode, int(sum(np.size(v) for v in u.values())))
    u_start = u
    opt = optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr)),
                                max_consecutive_errors=5)
    state = opt.init(u)
    history: list[dict] = []
    scale = None
    best = None
    for k in range(steps):
        ts = time.perf_counter()
        total, comps, nan_runs, grad = prob.value_and_grad(u, train_keys, mode)
        if scale is None:
            scale = 1.0 / total if math.isfinite(total) and total > 0 else 1.0
        gflat = np.asarray(ravel_pytree(grad)[0])
        rec = {"step": k, "loss": total, "components": comps, "nan_runs": nan_runs,
               "params": prob.physical(u), "grad_norm": float(np.linalg.norm(gflat) * scale),
               "wall_s": time.perf_counter() - ts}
        history.append(rec)
        if progress is not None:
            progress(rec)
        if math.isfinite(total) and (best is None or total < best[0]):
            best = (total, u, comps)
        g = jax.tree_util.tree_map(lambda x, c=scale: x * c, grad)
        upd, state = opt.update(g, state, u)
        u = canonical(optax.apply_updates(u, upd))
    t_final_eval = time.perf_counter()
    total, comps, nan_runs = prob.loss(u, train_keys)
    history.append({"step": steps, "loss": total, "components": comps, "nan_runs": nan_runs,
                    "params": prob.physical(u), "grad_norm": None,
                    "wall_s": time.perf_counter() - t_final_eval})
    if math.isfinite(total) and (best is None or total < best[0]):
        best = (total, u, comps)
    if best is None:
        best = (total, u, comps)
    before = history[0] if steps else history[-1]
    hb, hbc, hbn = prob.loss(u_start, held_keys)
    ha, hac, han = prob.loss(best[1], held_keys)
    return {
        "scenario": prob.scenario.get("name", ""),
        "params": list(prob.names),
        "mode": mode,
        "steps": steps, "batch": batch, "heldout": heldout, "seed": seed,
        "heldout_seed": seed + HELDOUT_SEED_OFFSET, "lr": lr, "clip": clip,
        "t_final": prob.spec.t_final, "dt": prob.spec.dt,
        "weights": dataclasses.asdict(prob.weights),
        "bounds": dict(prob.bounds),
        "params_before": prob.physical(u_start),
        "params_after": prob.physical(best[1]),
        "all_params_after": prob.all_physical(best[1]),
        "u_after": {k: _plain(v) for k, v in best[1].items()},
        "loss_before": before["loss"],
        "loss_after": best[0],
        "heldout_before": hb,
        "heldout_after": ha,
        "heldout_change": (ha - hb) / hb if hb > 0 else math.nan,
        "heldout_delta": ha - hb,
        "nan_runs": {"heldout_before": hbn, "heldout_after": han},
        "components": {"train_before": before["components"], "train_after": best[2],
                       "heldout_before": hbc, "heldout_after": hac},
        "history": history,
        "best_step": next(i for i, h in enumerate(history) if h["loss"] == best[0]),
        "wall_s": time.perf_counter() - t0,
    }
