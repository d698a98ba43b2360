"""Results as labelled datasets (xarray, NetCDF via h5netcdf) and JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc import __version__, signals

#: how :func:`jsonable` writes a non-finite float: ``"text"`` (NaN as null, +-inf as the
#: strings ``"inf"``/``"-inf"``: results and summaries, where an infinite threshold or bound
#: means something) or ``"null"`` (every non-finite number as null: the design report)
NONFINITE = ("text", "null")


def jsonable(v: Any, *, nonfinite: str = "text") -> Any:
    """``v`` with NumPy scalars/arrays, complex numbers and inf/NaN made JSON-safe (strict
    JSON: ``json.dumps(..., allow_nan=False)`` accepts the result).

    Mappings (keys as strings), lists, tuples and arrays are converted element by element; a
    complex number becomes its real part when its imaginary part is 0, else ``[re, im]``;
    non-finite floats as ``nonfinite`` says (:data:`NONFINITE`)."""
    if nonfinite not in NONFINITE:
        raise ValueError(f"nonfinite must be one of {list(NONFINITE)}, got {nonfinite!r}")
    return _jsonable(v, nonfinite == "text")


def _jsonable(v: Any, text: bool) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x, text) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x, text) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist(), text)
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, complex):
        return _jsonable(v.real, text) if v.imag == 0 else [_jsonable(v.real, text),
                                                             _jsonable(v.imag, text)]
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) or not text else ("inf" if v > 0 else "-inf")
    return v


def dumps(obj: Any) -> str:
    """JSON text of ``obj`` after :func:`jsonable`."""
    return json.dumps(jsonable(obj), indent=2)


def _force_unit(unit: str) -> str:
    """The generalised force conjugate to a coordinate of unit ``unit`` (UDUNITS)."""
    return {"m": "N", "rad": "N m"}.get(unit, f"N m/({unit})" if unit else "1")


def force_units(units: Sequence[str]) -> list[str]:
    """Units of the generalised forces conjugate to coordinates of units ``units``."""
    return [_force_unit(u) for u in units]


def state_units(units: Sequence[str]) -> list[str]:
    """Units of the state ``[q; q']`` (and the outputs) of coordinates of units ``units``."""
    return [*units, *(f"{u}/s" for u in units)]


def sensor_rows(Ds: Any, units: Sequence[str]) -> list[list[tuple[int, str]]]:
    """Per sensor-fault channel (a column of ``Ds`` (n, p)), the outputs it enters: a list
    of ``(row, unit)`` over the nonzero rows of that column, the unit from
    :func:`state_units` (rows past ``2 len(units)`` are left out). The one home of the
    sensor-channel unit rule (:func:`sensor_units`, the studies' residual units, the plots'
    axis labels)."""
    out_u = state_units(units)
    Ds = np.asarray(Ds, dtype=float)
    Ds = Ds[:, None] if Ds.ndim == 1 else Ds
    return [[(int(r), out_u[r]) for r in np.flatnonzero(Ds[:, j]) if r < len(out_u)]
            for j in range(Ds.shape[1])]


def sensor_units(Ds: Any, units: Sequence[str]) -> list[str]:
    """Unit of each sensor-fault channel (a column of ``Ds`` (n, p)): the unit of the outputs
    it enters when they share one, else ``"1"`` (e.g. the thesis' ``Ds = [0 -1 0 0 1 0]'``
    enters a position and a velocity)."""
    res = []
    for rows in sensor_rows(Ds, units):
        us = {u for _, u in rows}
        res.append(us.pop() if len(us) == 1 else "1")
    return res


#: (long_name, units) of the variables and coordinates of the result datasets; ``{key}`` is
#: filled per plant (one unit, or one per component: see :func:`describe`)
TRAJECTORY_ATTRS: dict[str, tuple[str, str]] = {
    "time": ("time", "s"),
    "realisation": ("realisation index", "1"),
    "seed": ("random seed (realisation i uses fold_in(key(seed), i))", "1"),
    "ok": ("realisation finished without NaN or divergence (1) or not (0)", "1"),
    "coord": ("generalised coordinate", "1"),
    "actuator": ("actuator fault channel", "1"),
    "input": ("control input", "1"),
    "sensor_fault": ("sensor fault channel (column of Ds)", "1"),
    "state": ("state component (q then q')", "1"),
    # the signals: their (long_name, units) from the one signal table
    **{k: (long, "{sensor}" if unit == signals.SENSOR_UNIT else unit)
       for k, (long, unit) in signals.attrs().items()},
}


def _units_coord(ds, var: str, units: Sequence[str]) -> str:
    """Add the per-component units of ``var`` as a string coordinate along its last
    dimension of ``len(units)`` components (``<dim>_units``, or ``<var>_units`` along
    ``realisation``); returns the coordinate's name."""
    dim = next(d for d in reversed(ds[var].dims) if ds.sizes[d] == len(units))
    name = f"{var}_units" if dim == "realisation" else f"{dim}_units"
    if name not in ds.coords:
        ds.coords[name] = (dim, np.asarray([str(u) for u in units]))
        ds[name].attrs.update(long_name=f"unit of each {dim} component (UDUNITS)", units="1")
    return name


def describe(ds, table: Mapping[str, tuple[str, str]],
             subs: Mapping[str, str | Sequence[str]] | None = None):
    """Give every data variable and coordinate of ``ds`` ``long_name`` and ``units`` (CF
    conventions, one UDUNITS string per variable) from ``table`` (``{name: (long_name,
    units)}``). A unit ``{key}`` is filled from ``subs``: a string is the unit; a sequence
    gives one unit per component along the variable's last dimension of that length: the
    variable's ``units`` when they agree, else they go to a string coordinate along that
    dimension (``<dim>_units``) that the variable's ``units_by`` attribute names (CF allows
    one unit per variable); along ``realisation`` always the coordinate. Names not in the table keep what they have or get their own
    name and ``1``. Returns ``ds``."""
    subs = dict(subs or {})
    for name in [*ds.data_vars, *ds.coords]:
        long, unit = table.get(name, (None, None))
        attrs = ds[name].attrs
        if long is not None:
            attrs["long_name"] = long
            key = unit[1:-1] if unit.startswith("{") and unit.endswith("}") else None
            val = subs.get(key, unit) if key else unit
            per_run = not isinstance(val, str) and ds[name].dims[-1:] == ("realisation",)
            if isinstance(val, str):
                attrs["units"] = val
            elif len(set(val)) == 1 and not per_run:  # (per realisation: the same layout in
                attrs["units"] = str(val[0])         # every chunk of a study, to concatenate)
            else:
                by = _units_coord(ds, name, list(val))  # (a new coordinate: fetch attrs anew)
                attrs = ds[name].attrs
                attrs.pop("units", None)
                attrs["units_by"] = by
        if "units_by" not in attrs:
            attrs.setdefault("long_name", str(name))
            attrs.setdefault("units", "1")
    return ds


def trajectories_dataset(traj: Mapping[str, np.ndarray], *, channels: Sequence[str],
                         coords: Sequence[str], seeds: Sequence[int], ok: np.ndarray,
                         scenario_toml: str, summary: Mapping[str, Any] | None = None,
                         units: Sequence[str] | None = None, Ds: Any = None,
                         name: str = ""):
    """``xarray.Dataset`` of recorded trajectories (``traj``: ``{signal: (R, T, k)}``, ``t``
    (R, T, 1)) with dims (realisation, time, component): ``time`` (T,) in s, ``realisation``
    (R,), the coordinate, input and fault channel names as coordinates; every variable has
    ``long_name`` and one UDUNITS ``units`` (or ``units_by``: see :func:`describe`) from
    ``units`` (the coordinates', e.g. ``("m", "m", "rad")``) and ``Ds`` (the sensor
    faults'). :meth:`jaxftc.scenarios.BuiltScenario.dataset` fills every label."""
    import xarray as xr

    t = np.asarray(traj["t"])[0, :, 0]
    m = len(coords)
    dims = signals.dims()
    data = {k: (("realisation", "time", dims[k]), np.asarray(v)) for k, v in traj.items()
            if k != "t"}
    ds = xr.Dataset(
        data,
        coords={
            "time": t,
            "realisation": np.arange(len(seeds)),
            "seed": ("realisation", np.asarray(seeds)),
            "ok": ("realisation", np.asarray(ok)),
            "coord": list(coords),
            "actuator": list(channels[:m]),
            "input": [f"tau{i + 1}" for i in range(m)],
            "sensor_fault": list(channels[m:]),
        },
        attrs={"scenario_toml": scenario_toml, "jaxftc_version": __version__,
               "summary_json": json.dumps(jsonable(summary or {})),
               "Conventions": "CF-1.8", **({"title": name} if name else {})},
    )
    u = list(units) if units is not None else ["1"] * m
    p = len(channels) - m
    sens = sensor_units(Ds, u) if Ds is not None else ["1"] * p
    return describe(ds, TRAJECTORY_ATTRS, {"coord": u, "force": force_units(u),
                                           "state": state_units(u), "sensor": sens})


def save_dataset(ds, path: str | Path) -> Path:
    """Write an ``xarray.Dataset`` as NetCDF (h5netcdf engine); returns the path.

    The file is written under a unique temporary name beside its target and renamed over it,
    so a reader never sees half a file, a leftover temporary of an earlier run is never in
    the way, and only a regular file (or nothing) is replaced: a device, FIFO, folder or a
    symlink to one at ``path`` is refused (:func:`jaxftc.inputs.output_target`), a symlink to
    a file has its target replaced."""
    from jaxftc import inputs
    from jaxftc.runtime import write_via_temp

    path = Path(path)
    target = inputs.output_target(path, "output")
    target.parent.mkdir(parents=True, exist_ok=True)
    write_via_temp(target, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"))
    return path


def _scenario_name(toml_text: str | None) -> str | None:
    import tomllib

    try:
        return tomllib.loads(toml_text or "").get("name") or None
    except (tomllib.TOMLDecodeError, TypeError):
        return None


def check_study_dataset(ds, option: str, path: Any, *, kinds: Sequence[str],
                        scenario: Mapping | None = None) -> None:
    """Refuse (:class:`~jaxftc.errors.InputKindError`) a dataset read for ``option`` that is
    not the ``--out`` of one of the studies ``kinds`` (a ``simulate --out`` file, a thresholds
    file, a chunk) or that was made for another scenario than ``scenario``; the message names
    what the file holds and what was expected."""
    from jaxftc.errors import InputKindError

    want = " or ".join(kinds)
    study = ds.attrs.get("study")
    if study is None:
        what = ("a `jaxftc simulate --out` file (trajectories)" if "time" in ds.dims
                else "no study's --out file")
        raise InputKindError(f"{option} {path}: is {what}, not the --out of a {want} study; "
                             f"give the .nc that `jaxftc {kinds[0]} ... --out` wrote")
    if "chunk_index" in ds.attrs:
        raise InputKindError(f"{option} {path}: is one chunk of a {study} study, not its "
                             "result; give the --out file (beside the .chunks folder)")
    if study not in kinds:
        raise InputKindError(f"{option} {path}: is the --out of a {study} study, not of a "
                             f"{want} study; give the .nc that `jaxftc {kinds[0]} ... --out` "
                             "wrote")
    if scenario is not None:
        made = _scenario_name(ds.attrs.get("scenario_toml"))
        name = scenario.get("name")
        if made and name and made != name:
            raise InputKindError(f"{option} {path}: was made for scenario {made!r}, not "
                                 f"{name!r}; give the file of this scenario, or run "
                                 f"`jaxftc {study} {made} ...`")


def check_thresholds(s: Mapping, option: str, path: Any, *,
                     scenario: Mapping | None = None) -> None:
    """Refuse (:class:`~jaxftc.errors.InputKindError`, ``ValueError``) a thresholds summary
    read for ``option`` whose thresholds are not finite and positive, or that was recorded
    for another scenario than ``scenario``."""
    from jaxftc.errors import InputKindError

    for key in ("thresholds", "far_thresholds"):
        vals = s.get(key)
        if isinstance(vals, Mapping):
            bad = {k: v for k, v in vals.items()
                   if isinstance(v, float) and not math.isfinite(v)}
            if bad:
                raise ValueError(f"{option} {path}: '{key}' must be finite positive numbers, "
                                 f"got {bad}; give thresholds of a finished study")
    made, name = s.get("scenario"), (scenario or {}).get("name")
    if made and name and made != name:
        raise InputKindError(f"{option} {path}: holds the thresholds of scenario {made!r}, "
                             f"not {name!r}; run `jaxftc thresholds {name} --json` for this "
                             "scenario, or give its file")
