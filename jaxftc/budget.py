"""The size of a piece of work, estimated before anything is compiled: refused when its memory
cannot fit, announced when it will take long.

The memory is ``runs x recorded samples x recorded values x 8 bytes`` (float64), counted
twice for what a batch returns (the device's buffers and the host's copy); the machine's
available memory is ``MemAvailable`` of ``/proc/meminfo`` (else the free physical pages).
The time is ``runs x steps / RATE``. A chunked study (:func:`study_estimate`) counts what
it keeps per realisation three times (the chunks' parts, their concatenation, the copy an
``--out`` write or a dataset operation makes) and what one running chunk holds twice.
No JAX, no NumPy.
"""

from __future__ import annotations

import os
import sys

from jaxftc.errors import WorkTooLargeError

#: closed-loop steps per second (realisations x steps) the thesis' scheme 1 runs on the
#: 2-core development machine under load (measured: 64 runs x 20,000 steps of
#: thesis-ch3-noise in 2.8 s, load average 11); a rough scale for the printed estimate
RATE = 4.5e5
#: a job whose estimate exceeds this many seconds has its estimate printed first
ANNOUNCE_S = 60.0
#: the share of the available memory a job may plan to use
MEMORY_SHARE = 0.8


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (None: unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _size(b: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if b < 1024 or unit == "PB":
            return f"{b:.3g} {unit}"
        b /= 1024
    return f"{b:.3g} PB"  # pragma: no cover


def estimate(runs: int, steps: int, samples: int, values: int, *, per_run: int = 0) -> dict:
    """``{"bytes", "seconds", "run_steps"}`` of ``runs`` realisations of ``steps`` steps that
    keep ``samples`` recorded samples of ``values`` numbers each and ``per_run`` numbers
    more (reductions)."""
    nbytes = 2 * 8 * runs * (samples * values + per_run)
    return {"bytes": nbytes, "seconds": runs * steps / RATE, "run_steps": runs * steps}


#: how many copies of a chunked study's kept numbers exist at its peak: the chunks' parts,
#: their concatenation, and the copy an ``--out`` write or a dataset operation makes (a GLR
#: confusion-style study of 64 x 300 x 4 measured 4.5 MB of host peak for 2.0 MB kept: the
#: parts and the concatenation, plus one chunk)
STUDY_COPIES = 3


def study_estimate(runs: int, steps: int, kept: int, chunk: int, transient: int) -> dict:
    """``{"bytes", "seconds", "run_steps"}`` of a chunked study (an upper bound of its peak
    memory): ``runs`` realisations of ``steps`` steps, each keeping ``kept`` float64 numbers
    to the end (:data:`STUDY_COPIES` copies), run ``chunk`` at a time, each running
    realisation holding ``transient`` numbers (what its batch returns: device buffers and
    host copy, twice): ``8 (STUDY_COPIES runs kept + 2 chunk transient)`` bytes."""
    nbytes = 8 * (STUDY_COPIES * runs * kept + 2 * min(chunk, runs) * transient)
    return {"bytes": nbytes, "seconds": runs * steps / RATE, "run_steps": runs * steps}


def check(what: str, est: dict, fix: str, *, available: int | None = None) -> None:
    """Refuse ``est`` (:func:`estimate`) with :class:`WorkTooLargeError` when its memory is
    over :data:`MEMORY_SHARE` of the available memory (the message names ``what``, the
    estimate and ``fix``); print the estimate to stderr when it runs over
    :data:`ANNOUNCE_S`."""
    avail = available_memory() if available is None else available
    if avail is not None and est["bytes"] > MEMORY_SHARE * avail:
        raise WorkTooLargeError(
            f"{what} needs about {_size(est['bytes'])} of memory (estimated before "
            f"compiling), more than the {_size(avail)} available; {fix}")
    if est["seconds"] > ANNOUNCE_S:
        print(f"jaxftc: estimate: {what}: {est['run_steps']:.3g} realisation-steps, about "
              f"{_size(est['bytes'])} of results and {est['seconds'] / 60:.3g} min at "
              f"~{RATE:.2g} steps/s (2 cores); Ctrl-C stops it", file=sys.stderr)
