"""The per-step signals of the closed loop: one table of what each is, its length and its
labels in a result dataset.

:data:`TABLE` is read by the simulation (the length of each signal in a ``reduce``/``exceed``
vector: :func:`sizes`), by the closed loop's documentation of what can be recorded
(:func:`descriptions`, ``jaxftc.closedloop.SIGNALS``) and by the NetCDF writer (dimension,
``long_name`` and ``units``: :mod:`jaxftc.io`).
"""

from __future__ import annotations

import dataclasses

#: unit placeholders of :attr:`Signal.units`, filled per plant by :mod:`jaxftc.io`
SENSOR_UNIT = "unit of the measured output (Ds column)"


@dataclasses.dataclass(frozen=True)
class Signal:
    """One signal.

    Attributes:
        size: its length: ``"1"``, ``"m"`` (coordinates, inputs, actuator channels), ``"n"``
        (states/outputs) or ``"p"`` (columns of ``Ds``). description: what it is (with its
        length in brackets). dim: the dataset dimension of its components (None: not stored
        in a trajectory dataset). long_name, units: CF attributes in the dataset (``{coord}``,
        ``{force}``, ``{state}`` filled per plant).
    """

    size: str
    description: str
    dim: str | None = None
    long_name: str | None = None
    units: str | None = None


TABLE: dict[str, Signal] = {
    "t": Signal("1", "time (s), 1"),
    "x": Signal("n", "plant state [q; q'] (n)", "state", "plant state (q, q')", "{state}"),
    "e": Signal("m", "tracking error x1 - xd (m), units of q", "coord",
                "tracking error q - q_d", "{coord}"),
    "xd": Signal("m", "reference xd (m)", "coord", "reference position q_d", "{coord}"),
    "tau": Signal("m", "commanded (saturated) input (m)", "input",
                  "commanded generalised force", "{force}"),
    "fa": Signal("m", "true actuator fault: applied minus commanded input (m)", "actuator",
                 "actuator fault", "{force}"),
    "fa_hat": Signal("m", "actuator-fault estimate, unfiltered (m)", "actuator",
                     "actuator fault estimate", "{force}"),
    "fa_err": Signal("m", "fa_hat - fa (m)", "actuator",
                     "actuator fault estimation error f_hat - f", "{force}"),
    "fs": Signal("p", "true sensor fault along the columns of Ds (p)", "sensor_fault",
                 "sensor fault", SENSOR_UNIT),
    "fs_hat": Signal("p", "sensor-fault estimate, unfiltered (p)", "sensor_fault",
                     "sensor fault estimate", SENSOR_UNIT),
    "fs_err": Signal("p", "fs_hat - fs (p)", "sensor_fault", "sensor fault estimation error",
                     SENSOR_UNIT),
    "rfa": Signal("m", "low-pass filtered fa_res: actuator residual (m)", "actuator",
                  "filtered actuator residual", "{force}"),
    "fa_res": Signal("m", "actuator-fault estimate fed to the residual filter: fa_hat "
                          "(residual 'smo') or the ESO's M(q_e) a_e (residual 'eso') (m)"),
    "rfs": Signal("p", "low-pass filtered fs_hat: sensor residual (p)", "sensor_fault",
                  "filtered sensor residual", SENSOR_UNIT),
    "x_hat": Signal("n", "fault-corrected state estimate (n)", "state", "estimated state",
                    "{state}"),
    "dc": Signal("m", "ocean-current force (m)", "input", "ocean current disturbance",
                 "{force}"),
}


def descriptions() -> dict[str, str]:
    """``{name: description}`` of every signal, in table order."""
    return {k: s.description for k, s in TABLE.items()}


def sizes(m: int, n: int, p: int) -> dict[str, int]:
    """``{name: length}`` of every signal for a plant with ``m`` coordinates, ``n`` states and
    ``p`` columns of ``Ds``."""
    dim = {"1": 1, "m": m, "n": n, "p": p}
    return {k: dim[s.size] for k, s in TABLE.items()}


def dims() -> dict[str, str]:
    """``{name: dataset dimension}`` of the signals a trajectory dataset stores."""
    return {k: s.dim for k, s in TABLE.items() if s.dim is not None}


def attrs() -> dict[str, tuple[str, str]]:
    """``{name: (long_name, units)}`` of the signals a trajectory dataset stores."""
    return {k: (s.long_name, s.units) for k, s in TABLE.items() if s.long_name is not None}
