"""The built scenario: one typed object every consumer takes.

:class:`BuiltScenario` is what :func:`jaxftc.scenarios.build` returns: the validated scenario
data (the merged dict, read through :meth:`BuiltScenario.section` with its defaults) and what
was built from it: the closed loop's :class:`~jaxftc.closedloop.LoopParams` (plant, model,
design, gains, trajectory, faults, noise, current), its :class:`~jaxftc.simulate.SimSpec`, the
checked design (with its report), the fault channels and the :class:`Residuals`, the
layout of the residual channels the studies threshold.

The consumers add only what is theirs: the Monte Carlo studies' :class:`~jaxftc.studies.Prepared`
is a fault-free :class:`BuiltScenario` seen through its :class:`Residuals`
(:meth:`~jaxftc.studies.Prepared.of`), the tuning :class:`~jaxftc.tuning.Problem` a
:class:`BuiltScenario` with its parameter set and loss data.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from jaxftc.scenarios.schema import section as _section

if TYPE_CHECKING:  # pragma: no cover
    from jaxftc.closedloop import LoopParams
    from jaxftc.simulate import SimSpec


def channel_names(m: int, p: int) -> tuple[str, ...]:
    """Fault channel names: ``fa1..fam``, then ``fs`` (one Ds column) or ``fs1..fsp``."""
    fs = ("fs",) if p == 1 else tuple(f"fs{j + 1}" for j in range(p))
    return tuple(f"fa{i + 1}" for i in range(m)) + fs


@dataclasses.dataclass(frozen=True)
class Residuals:
    """The residual channels of a design, as the studies threshold them.

    One channel per actuator residual ``rfa_i`` (``fa1..fam``); for one ``Ds`` column one
    channel per output row the sensor fault reaches (``fs1, fs2, ..``: ``|Ds[row]| rfs``, all
    of class ``fs``), for ``p`` columns one channel per column (``fs1..fsp``, each its own
    class).

    Attributes:
        channels: (c,) residual channel names. elem: (c,) index of each channel in the
        concatenated ``(rfa, rfs)`` reduce vector. scale: (c,) factor from that element to the
        channel (``|Ds[row]|`` for sensor rows). classes: fault classes (``fa1..``,
        ``fs``/``fs1..``, ``none``). class_channels: ``{class: indices of its channels}``.
        exceed: the ``exceed`` signals of :class:`~jaxftc.simulate.SimSpec` that watch one
        element per channel.
    """

    channels: tuple[str, ...]
    elem: np.ndarray
    scale: np.ndarray
    classes: tuple[str, ...]
    class_channels: dict
    exceed: tuple[str, ...]

    @classmethod
    def of_design(cls, m: int, Ds: Any) -> Residuals:
        """The layout of a design with ``m`` actuator channels and sensor-fault matrix ``Ds``
        (n, p)."""
        Ds = np.asarray(Ds)
        n, p = Ds.shape
        chans = [f"fa{i + 1}" for i in range(m)]
        elem = list(range(m))
        scale = [1.0] * m
        cls_ch: dict[str, list[int]] = {f"fa{i + 1}": [i] for i in range(m)}
        if p == 1:
            rows = [r for r in range(n) if Ds[r, 0] != 0]
            for j, r in enumerate(rows):
                chans.append(f"fs{j + 1}")
                elem.append(m)
                scale.append(abs(float(Ds[r, 0])))
            cls_ch["fs"] = list(range(m, m + len(rows)))
            exceed = ("rfa",) + ("rfs",) * len(rows)
        else:
            for j in range(p):
                chans.append(f"fs{j + 1}")
                elem.append(m + j)
                scale.append(1.0)
                cls_ch[f"fs{j + 1}"] = [m + j]
            exceed = ("rfa", "rfs")
        return cls(tuple(chans), np.asarray(elem), np.asarray(scale, dtype=float),
                   (*cls_ch, "none"), {k: tuple(v) for k, v in cls_ch.items()}, exceed)

    @classmethod
    def per_fault_channel(cls, channels: Sequence[str]) -> Residuals:
        """One residual channel per fault channel (``fa1..fam``, ``fs`` or ``fs1..fsp``),
        each its own class, unscaled: the layout of a detector that estimates each fault
        channel directly (e.g. :mod:`jaxftc.detectability`)."""
        ch = tuple(channels)
        return cls(ch, np.arange(len(ch)), np.ones(len(ch)), (*ch, "none"),
                   {c: (i,) for i, c in enumerate(ch)}, ())


@dataclasses.dataclass(frozen=True)
class BuiltScenario:
    """A validated scenario and what was built from it (:func:`jaxftc.scenarios.build`).

    Attributes:
        scenario: the merged, validated scenario dict (read it with :meth:`section`).
        params: :class:`LoopParams` (plant, model, design, gains, trajectory, faults, noise,
        current, saturation, initial state). spec: :class:`SimSpec`. design_result: the
        checked design (with its report). channels: fault channel names (``fa1..fam``, then
        ``fs`` or ``fs1..fsp``). coords, units: coordinate names and units. residuals: the
        residual channel layout (:class:`Residuals`, from the design).
    """

    scenario: dict
    params: LoopParams
    spec: SimSpec
    design_result: Any
    channels: tuple[str, ...]
    coords: tuple[str, ...]
    units: tuple[str, ...]
    residuals: Residuals | None = None

    @property
    def m(self) -> int:
        """Number of generalised coordinates (and actuator fault channels)."""
        return self.params.model.m

    @property
    def p(self) -> int:
        """Number of sensor fault channels (columns of ``Ds``)."""
        return len(self.channels) - self.m

    @property
    def n(self) -> int:
        """Number of outputs (states ``[q; q']``)."""
        return int(self.params.x0.shape[-1])

    @property
    def fault_specs(self) -> list[dict]:
        """The scenario's ``[[faults]]`` tables."""
        return list(self.scenario.get("faults", []))

    @property
    def controller(self) -> str:
        """The name of the loop's controller (a registered kind, or a user's object's name)."""
        return self.spec.loop.controller_name

    @property
    def design(self):
        """The :class:`~jaxftc.design.Design` in the loop (``params.design``)."""
        return self.params.design

    def section(self, name: str) -> dict:
        """A section of the scenario with its defaults filled in."""
        return _section(self.scenario, name)

    def replace(self, **changes) -> BuiltScenario:
        """A copy with fields replaced (e.g. ``params=``)."""
        return dataclasses.replace(self, **changes)

    @property
    def name(self) -> str:
        """The scenario's name (``""`` when it has none)."""
        return str(self.scenario.get("name", ""))

    def dataset(self, result, *, seeds: Sequence[int] | None = None,
                summary: dict | None = None):
        """The recorded trajectories of ``result`` (a :class:`~jaxftc.simulate.SimResult` of
        this scenario: one realisation, ``traj`` of (T, k), or a batch, (R, T, k)) as an
        ``xarray.Dataset`` labelled from this scenario: dims (realisation, time, component)
        with ``time`` (T,) in s, ``realisation`` (R,), the coordinate, input and fault channel
        names as coordinates, one UDUNITS unit per variable (``units``, or ``units_by``
        naming a per-component unit coordinate where they differ: :func:`jaxftc.io.describe`)
        and the scenario (TOML) and ``summary`` as attributes.

        ``seeds``: the realisations' indices (default ``0 .. R-1``). Raises ``ValueError``
        when ``result`` recorded no trajectories (build with ``decimate`` > 0)."""
        from jaxftc import io
        from jaxftc.scenarios.schema import to_toml

        traj = {k: np.asarray(v) for k, v in result.traj.items()}
        if "t" not in traj:
            raise ValueError("the result recorded no trajectories: build the scenario with "
                             "decimate >= 1 (scenarios.build(sc, decimate=1)) or record=True")
        one = traj["t"].ndim == 2
        if one:
            traj = {k: v[None] for k, v in traj.items()}
        ok = np.atleast_1d(np.asarray(result.ok))
        runs = traj["t"].shape[0]
        seeds = list(range(runs)) if seeds is None else list(seeds)
        return io.trajectories_dataset(traj, channels=self.channels, coords=self.coords,
                                       seeds=seeds, ok=ok, scenario_toml=to_toml(self.scenario),
                                       summary=summary, units=self.units,
                                       Ds=np.asarray(self.params.design.Ds), name=self.name)


class OnBuilt:
    """What a consumer's object around a :class:`BuiltScenario` (its attribute ``built``)
    reads through to it: the studies' ``Prepared``, the tuning ``Problem``."""

    built: BuiltScenario

    @property
    def params(self) -> LoopParams:
        """The closed loop's :class:`~jaxftc.closedloop.LoopParams` (``built.params``)."""
        return self.built.params

    @property
    def spec(self) -> SimSpec:
        """The :class:`~jaxftc.simulate.SimSpec` (``built.spec``)."""
        return self.built.spec

    @property
    def controller(self) -> str:
        return self.built.controller

