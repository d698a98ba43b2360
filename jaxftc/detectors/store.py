"""The GLR detector's realisations as a chunked, resumable study with a NetCDF store.

The chunks, fingerprints, the durable ``<out>.chunks/`` folder and the resume are those of the
residual studies (:func:`jaxftc.studies.engine.run_study`); this module supplies the GLR's
chunk runner (:func:`jaxftc.detectors.run.run_batch` on the realisations of
:func:`jaxftc.studies.realisation_inputs`) and its dataset: per realisation and noise-hold
sample the statistics of every hypothesis (``glr``, ``llr``, ``C_ref``) and the filter's NIS,
with CF ``long_name``/``units`` attributes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from jaxftc import studies as mc
from jaxftc.detectors import run as R

#: the per-sample fields stored: (hypothesis-wise?, long_name, units)
FIELDS = {
    "glr": (True, "unknown-size GLR statistic d^2/C, maximum over the candidate onsets", "1"),
    "llr": (True, "known-size log-likelihood ratio nu0 d - nu0^2 C / 2, maximum over the "
                  "candidate onsets (floored at 0)", "1"),
    "C_ref": (True, "signature energy C of the onset ref_age samples ago (d' = |nu0| "
                    "sqrt(C_ref)): the inverse square of the hypothesis' size unit",
              "{C_ref}"),
    "nis": (False, "normalised innovation squared of the EKF (NaN at the first sample)", "1"),
}
ATTRS = {
    **{k: (v[1], v[2]) for k, v in FIELDS.items()},
    "ok": ("realisation finished without NaN or divergence (1) or not (0)", "1"),
    "realisation": ("realisation index i (key fold_in(key(seed), i))", "1"),
    "sample": ("noise-hold sample time t_k = k Ts (the sensor read at the hold's start)", "s"),
    "hypothesis": ("fault hypothesis of the GLR bank", "1"),
    "class": ("fault class of the realisation", "1"),
    "onset": ("fault onset", "s"),
    "magnitude": ("fault magnitude (a force for fa classes, the sensor's unit for fs)",
                  "{magnitude}"),
    "seed": ("random seed of the study", "1"),
}


def _fingerprint_extra(su) -> dict:
    """What besides the scenario and protocol determines a GLR chunk: the detector's static
    spec and the filter's numbers."""
    return {"detector": repr(su.ds), "ekf": [np.asarray(x).tolist() for x in
                                             jax.tree_util.tree_leaves(su.ep)]}


def _runner(su, fields: Sequence[str]):
    def run_chunk(prep, proto, base_key, indices, *, shard=True, progress=False):
        params = mc.scaled_params(prep.built.params, proto.noise_scale)
        pa = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, params), faults=0)
        keys, f, _, onset, code = mc.realisation_inputs(prep, proto, base_key, indices)
        out, cs, _ = R.run_batch(dataclasses.replace(params, faults=f), su.ep, keys, su.ds, pa,
                                 shard=shard)
        data = {k: out[k] for k in (*fields, "ok")}
        data.update(onset=np.asarray(onset), code=np.asarray(code))
        return data, cs

    return run_chunk


def describe(ds, prep=None):
    """CF ``long_name``/``units`` on the GLR dataset's variables and coordinates (one
    UDUNITS unit per variable, per hypothesis or realisation where they differ: see
    :func:`jaxftc.io.describe`; ``prep`` gives the classes' units)."""
    from jaxftc import io
    from jaxftc.studies.engine import class_units

    by_class = class_units(prep) if prep is not None else {}

    def inv_sq(u: str) -> str:
        return "1" if u == "1" else (f"{u}^-2" if u.isalpha() else f"({u})^-2")

    subs = {"magnitude": [by_class.get(str(c), "1") for c in ds["class"].values]
            if "class" in ds.coords else "1",
            "C_ref": [inv_sq(by_class.get(str(h), "1")) for h in ds["hypothesis"].values]
            if "hypothesis" in ds.coords else "1"}
    ds.attrs.setdefault("Conventions", "CF-1.8")
    return io.describe(ds, ATTRS, subs)


def _to_dataset(su, fields: Sequence[str]):
    def to_dataset(prep, proto, data, indices, seed, attrs):
        import xarray as xr

        nb = su.ds.n_blocks
        dims = {True: ("realisation", "sample", "hypothesis"), False: ("realisation", "sample")}
        cls = np.array([prep.classes[c] for c in data["code"]], dtype=object).astype(str)
        mags = np.asarray(proto.templates.magnitude)[data["code"]]
        ds = xr.Dataset(
            {**{k: (dims[FIELDS[k][0]], np.asarray(data[k])) for k in fields},
             "ok": ("realisation", np.asarray(data["ok"]).astype(np.int8))},
            coords={"realisation": np.asarray(indices, dtype=np.int64),
                    "sample": np.arange(nb) * su.Ts, "hypothesis": list(su.names),
                    "class": ("realisation", cls), "onset": ("realisation", data["onset"]),
                    "magnitude": ("realisation", mags),
                    "seed": ("realisation", np.full(len(indices), seed, dtype=np.int64))},
            attrs={**attrs, "detector": "glr"})
        return describe(ds, prep)

    return to_dataset


#: the per-sample outputs of :func:`jaxftc.detectors.run.run_batch` per hypothesis (``glr``,
#: ``llr``, ``age``, ``nu_hat``, ``C_llr``, ``C_ref``) and without (``nis``), what a chunk
#: returns (no thresholds: no accommodation outputs)
BATCH_FIELDS_H, BATCH_FIELDS_1 = 6, 1


def per_run_numbers(su, fields: Sequence[str]) -> tuple[int, int]:
    """``(kept, returned)`` numbers per realisation: the stored ``fields`` (``nb x H`` for a
    hypothesis-wise field, ``nb`` else; ``nb`` noise-hold samples, ``H`` hypotheses) plus
    ``ok``, onset, class code, magnitude and seed; and what its chunk's batch returns
    (:data:`BATCH_FIELDS_H` ``nb x H`` + :data:`BATCH_FIELDS_1` ``nb``, plus the same
    five), for :func:`jaxftc.budget.study_estimate`."""
    nb, H = int(su.ds.n_blocks), len(su.names)
    kept = sum(nb * H if FIELDS[f][0] else nb for f in fields) + 5
    return kept, max(kept, BATCH_FIELDS_H * nb * H + BATCH_FIELDS_1 * nb + 5)


def run(su, proto: mc.Protocol, n: int, *, seed: int = 0, chunk: int = 100,
        out: str | Path | None = None, max_chunks: int | None = None, shard: bool = True,
        study: str = "glr", fields: Sequence[str] = ("glr", "llr", "C_ref", "nis")):
    """Realisations ``0 .. n-1`` of ``proto`` with the detector of ``su`` (a
    :class:`jaxftc.detectors.study.Setup`), in chunks of ``chunk``; with ``out`` every finished
    chunk is written to ``<out>.chunks/`` and a re-run with the same arguments resumes.

    Returns ``(res, ds, timing)``: ``res`` as :func:`jaxftc.detectors.study.run` (``{field:
    (n, nb, H) or (n, nb)}``, ``ok``, ``onset``, ``code``), the dataset and the engine's
    timing; ``(None, None, timing)`` when ``max_chunks`` stopped it first."""
    from jaxftc.studies.engine import run_study

    if n < 1:
        raise ValueError(f"need at least one realisation, got {n}")
    bad = [f for f in fields if f not in FIELDS]
    if bad:
        raise ValueError(f"unknown GLR field(s) {bad}; valid: {list(FIELDS)}")
    kept, returned = per_run_numbers(su, fields)
    ds, timing = run_study(su.prep, proto, n, seed=seed, chunk=chunk, out=out,
                           max_chunks=max_chunks, shard=shard, study=study,
                           runner=_runner(su, fields), to_dataset=_to_dataset(su, fields),
                           fingerprint_extra=_fingerprint_extra(su), kept_per_run=kept,
                           chunk_per_run=returned)
    if ds is None:
        return None, None, timing
    describe(ds, su.prep)
    ds.attrs["detector"] = "glr"
    classes = list(su.prep.classes)
    res = {k: np.asarray(ds[k].values) for k in fields}
    res.update(ok=np.asarray(ds["ok"].values).astype(bool),
               onset=np.asarray(ds["onset"].values),
               code=np.array([classes.index(c) for c in ds["class"].values], dtype=np.int64),
               compile_s=timing["compile_s"], run_s=timing["run_s"])
    return res, ds, timing
