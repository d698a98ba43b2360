"""The EKF + GLR detector's settings and the bank's structure: the one home of the
defaults (:data:`DEFAULTS`, :data:`NO_CURRENT`), of the bank's configuration from a window and
stride (:func:`bank_config`) and of the hypotheses made from a study's fault classes
(:func:`hypotheses_from_faults`). Below both the watching loop (:mod:`jaxftc.detectors.run`)
and the acting observer (:mod:`jaxftc.detectors.active`), which read them."""

from __future__ import annotations

import numpy as np

from jaxftc.detectors import glr

#: detector settings (all configurable by keyword)
DEFAULTS = {
    "window_s": 20.0,   # s, candidate onsets over the last window_s seconds (hold resolution)
    "substeps": 1,      # RK4 steps per hold in the EKF prediction
    "stride": 1,        # holds between candidate onsets (1: hold resolution)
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
