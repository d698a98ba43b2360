"""Monte Carlo studies as one jitted batch per chunk [thesis 3.5, Tables 3.1, 3.2, 4.1; reference §6].

Two studies share one compiled program (``jit(vmap(scan))`` of :func:`jaxftc.simulate.simulate`
with running reductions only, never trajectories):

- **thresholds** (:func:`thresholds`): fault-free realisations of a noisy scenario; per run and
  residual channel the largest ``|r|`` over ``[transient, t_final)``; the threshold of a channel is
  the largest value over the runs (the thesis' rule) and, beyond the thesis, the threshold for a
  target per-run false-alarm probability ``alpha``: the ``ceil((1 - alpha) n)``-th order statistic
  of the per-run maxima, with an exact Clopper-Pearson bound on the false-alarm probability there.
- **confusion** (:func:`confusion`): one fault per run, classes ``fa1..fam``, ``fs`` (or
  ``fs1..fsp`` when ``Ds`` has several columns) and ``none``; onset uniform in ``onset_range``
  (drawn from the realisation's key), noise and current scaled (10 % larger by default); the
  decision is the channel with the largest ratio of mean ``|r_j|`` over ``[onset + 5, onset +
  15)`` to its threshold, ``none`` if all ratios are below 1 (reference §6).

Residual channels: ``fa1..fam`` are the filtered actuator-fault estimates ``rfa``; with one
``Ds`` column the sensor channels are the filtered estimate ``rfs`` seen on every output row
where ``Ds`` is non-zero (``fs1`` = position sensor 2 and ``fs2`` = velocity sensor 5 for the
thesis' ``Ds = [0 -1 0 0 1 0]'``: ``|Ds[1] rfs|``, ``|Ds[4] rfs|``); with several columns the
channels are the components of ``rfs``.

Randomness: realisation ``i`` uses ``fold_in(key(seed), i)`` (noise and current streams inside
:mod:`jaxftc.disturbances`, the fault onset from ``fold_in(., ONSET_STREAM)``) and its class is
``classes[i % len(classes)]``, so a realisation does not depend on the batch, the chunk or the
number of runs.

Durability: realisations run in chunks of ``chunk``; with ``out`` given each finished chunk is
written at once (atomically: temp file + rename) to ``<out>.chunks/chunk_NNNNNN.nc`` with a
fingerprint of everything that determines it; a re-run with the same arguments loads the
finished chunks and computes only the missing ones, so it ends with exactly the same result.
The combined per-realisation :class:`xarray.Dataset` is written to ``out`` (NetCDF, h5netcdf).

Modules: :mod:`~jaxftc.studies.stats` (pure
statistics), :mod:`~jaxftc.studies.setup` (settings, :class:`Prepared`, :class:`Protocol`,
realisation inputs), :mod:`~jaxftc.studies.engine` (chunks, the durable NetCDF store), one
module per study (:mod:`~jaxftc.studies.thresholds`, :mod:`~jaxftc.studies.confusion`,
:mod:`~jaxftc.studies.roc`, :mod:`~jaxftc.studies.detection`,
:mod:`~jaxftc.studies.precision`, :mod:`~jaxftc.studies.sweep`, the comparison of control
laws :mod:`~jaxftc.studies.laws` with :mod:`~jaxftc.studies.laws_report`; their shared head
and tail in :mod:`~jaxftc.studies.common` and :func:`~jaxftc.studies.engine.finish`) and
:mod:`~jaxftc.studies.report` (tables and figures, one :func:`save_figure`).
"""

from __future__ import annotations

from jaxftc.studies.common import faults_meta, faulty_setup, protocol_meta
from jaxftc.studies.confusion import confusion, decide, summarize_confusion
from jaxftc.studies.detection import DEFAULT_FACTORS, detection_vs_size, summarize_detection
from jaxftc.studies.engine import (
    CHUNK_FORMAT,
    CHUNK_PER_DEVICE,
    STUDY_ATTRS,
    default_chunk,
    describe_study,
    finish,
    result_dtypes,
    run_chunk,
    run_study,
)
from jaxftc.studies.laws import DEFAULT_LAWS, LAWS, Law, compare_laws, resolve_laws
from jaxftc.studies.laws_report import laws_crossover, laws_table, summarize_laws
from jaxftc.studies.precision import precision
from jaxftc.studies.report import (
    SWEEP_KEY_UNITS,
    accuracy_crossing,
    confusion_table,
    detection_table,
    plot_confusion,
    plot_detection,
    plot_roc,
    plot_sweep_accuracy,
    plot_thresholds,
    precision_table,
    roc_table,
    save_figure,
    thresholds_table,
)
from jaxftc.studies.roc import roc, summarize_roc
from jaxftc.studies.setup import (
    BEFORE_S,
    DEFAULT_FAULTS,
    DEFAULTS,
    ONSET_STREAM,
    THESIS_CONFUSION,
    THESIS_THRESHOLDS,
    THRESHOLD_SEED_OFFSET,
    WINDOWS,
    Prepared,
    Protocol,
    cast_prepared,
    channel_units,
    class_faults,
    float_dtype,
    noise_free,
    prepare,
    realisation_factors,
    realisation_inputs,
    scaled_params,
    settings,
    study_horizon,
    thesis_plant,
)
from jaxftc.studies.stats import (
    auc_mann_whitney,
    clopper_pearson,
    clopper_pearson_upper,
    far_threshold,
    roc_curve,
    threshold_grid,
)
from jaxftc.studies.sweep import SWEEP_KEYS, read_sweep
from jaxftc.studies.thresholds import (
    study_thresholds,
    summarize_thresholds,
    threshold_protocol,
    thresholds,
)

__all__ = [
    "DEFAULT_LAWS",
    "LAWS",
    "Law",
    "compare_laws",
    "laws_crossover",
    "laws_table",
    "resolve_laws",
    "summarize_laws",
    "thesis_plant",
    "STUDY_ATTRS",
    "SWEEP_KEYS",
    "BEFORE_S",
    "CHUNK_FORMAT",
    "CHUNK_PER_DEVICE",
    "DEFAULTS",
    "DEFAULT_FACTORS",
    "DEFAULT_FAULTS",
    "ONSET_STREAM",
    "Prepared",
    "Protocol",
    "SWEEP_KEY_UNITS",
    "THESIS_CONFUSION",
    "THESIS_THRESHOLDS",
    "THRESHOLD_SEED_OFFSET",
    "WINDOWS",
    "accuracy_crossing",
    "auc_mann_whitney",
    "cast_prepared",
    "channel_units",
    "class_faults",
    "clopper_pearson",
    "clopper_pearson_upper",
    "confusion",
    "confusion_table",
    "decide",
    "default_chunk",
    "describe_study",
    "detection_table",
    "detection_vs_size",
    "far_threshold",
    "faults_meta",
    "faulty_setup",
    "finish",
    "float_dtype",
    "noise_free",
    "plot_confusion",
    "plot_detection",
    "plot_roc",
    "plot_sweep_accuracy",
    "plot_thresholds",
    "precision",
    "precision_table",
    "prepare",
    "protocol_meta",
    "realisation_factors",
    "read_sweep",
    "realisation_inputs",
    "result_dtypes",
    "roc",
    "roc_curve",
    "roc_table",
    "run_chunk",
    "run_study",
    "save_figure",
    "scaled_params",
    "settings",
    "study_horizon",
    "study_thresholds",
    "summarize_confusion",
    "summarize_detection",
    "summarize_roc",
    "summarize_thresholds",
    "threshold_grid",
    "threshold_protocol",
    "thresholds",
    "thresholds_table",
]
