"""The one reader of scenario fault specs (``[[faults]]`` tables, ``dict`` per fault).

:func:`parse` turns a spec into a :class:`FaultSpec` with every default filled in and its
channel numbered among the fault channels ``fa1..fam, fs1..fsp``; the run summary
(:mod:`jaxftc.metrics`), the tuning losses, the scenario build (its late-fault warning) and
:func:`jaxftc.faults.build_faults` (which checks the specs and turns them into the closed
loop's arrays) read specs through it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping

#: kinds whose value after the ramp is constant (the fault's hold value is its magnitude)
HOLDING = ("step", "ramp_hold")


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    """One fault spec, defaults filled in.

    Attributes:
        kind: ``step``, ``ramp_hold``, ... (:data:`jaxftc.faults.KINDS`). target:
        ``actuator`` or ``sensor``. channel: index among ``fa1..fam, fs1..fsp`` (an actuator
        channel ``c`` is ``c``, a ``Ds`` column ``j`` is ``m + j``); None for a sensor fault
        with an explicit output ``direction`` (outside the columns of ``Ds``). onset: s.
        magnitude: fault units. duration: s (ramp length). period: s. duty: 1.
    """

    kind: str
    target: str
    channel: int | None
    onset: float
    magnitude: float
    duration: float
    period: float
    duty: float

    @property
    def end(self) -> float:
        """End of the ramp, s (``onset + duration``)."""
        return self.onset + self.duration

    @property
    def holds(self) -> bool:
        """Whether the fault's value is constant after its ramp (:data:`HOLDING`)."""
        return self.kind in HOLDING


def parse(f: Mapping, m: int) -> FaultSpec:
    """A fault spec (a ``[[faults]]`` table) of a plant with ``m`` actuator channels."""
    target = f.get("target", "actuator")
    if target == "actuator":
        channel: int | None = int(f.get("channel", 0))
    elif "direction" in f:
        channel = None
    else:
        channel = m + int(f.get("channel", 0))
    return FaultSpec(kind=f.get("kind", "step"), target=target, channel=channel,
                     onset=float(f.get("onset", 0.0)), magnitude=float(f.get("magnitude", 0.0)),
                     duration=float(f.get("duration", 0.0)), period=float(f.get("period", 0.0)),
                     duty=float(f.get("duty", 0.5)))


def parse_all(specs: Iterable[Mapping], m: int) -> list[FaultSpec]:
    """:func:`parse` of each spec."""
    return [parse(f, m) for f in specs]


def late(specs: Iterable[Mapping], t_final: float) -> list[tuple[int, float]]:
    """``(index, onset)`` of the faults that start at or after ``t_final`` (s): they never
    act in the run."""
    out = []
    for i, f in enumerate(specs):
        on = float(f.get("onset", 0.0))
        if on >= t_final:
            out.append((i, on))
    return out
