"""The interleaved A/B timing shared by the cost benchmarks (``active_cost.py``,
``unify_cost.py``, ``glr_cost.py``): run the variants in turn, A B A B ..., and summarise the
ratio of one to the other as the best of each and the median of the rounds' ratios, with the
load average (timings on a shared machine are quoted only with it)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping


def interleave(cases: Mapping[str, Callable[[], float]], repeats: int) -> dict[str, list]:
    """``repeats`` rounds, each calling every case once in order; each call returns the
    seconds it measured. Returns ``{case: [seconds per round]}``."""
    runs: dict[str, list] = {k: [] for k in cases}
    for _ in range(repeats):
        for k, f in cases.items():
            runs[k].append(f())
    return runs


def ratio_summary(runs: Mapping[str, list], num: str, den: str, steps: int) -> dict:
    """``us_per_realisation_step`` per case (best round), ``ratio_best`` (best ``num`` over
    best ``den``) and ``ratio_median`` (median over the rounds of ``num / den``)."""
    import numpy as np

    rounds = [x / y for x, y in zip(runs[num], runs[den], strict=True)]
    return {"us_per_realisation_step": {k: 1e6 * min(v) / steps for k, v in runs.items()},
            "ratio_best": min(runs[num]) / min(runs[den]),
            "ratio_median": float(np.median(rounds)), "loadavg_after": os.getloadavg()}


def write(out: dict, path: str | None, show: bool = True) -> int:
    """Print ``out`` as JSON (``show``) and write it to ``path`` (None: not written); 0."""
    if show:
        print(json.dumps(out, indent=1))
    if path:
        with open(path, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0
