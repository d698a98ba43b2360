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
    """The generalised force conjugate to a coordinate of unit ``unit``."""
    return {"m": "N", "rad": "N m"}.get(unit, f"N m / ({unit})" if unit else "1")


def _joined(units: Sequence[str]) -> str:
    """One unit if all components share it, else the list (``m, m, rad``)."""
    return units[0] if len(set(units)) == 1 else ", ".join(units)


#: (long_name, units) of the variables and coordinates of the result datasets; a unit list
#: such as ``m, m, rad`` gives the unit of each component along the variable's last dimension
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
    **signals.attrs(),
}


def describe(ds, table: Mapping[str, tuple[str, str]], subs: Mapping[str, str] | None = None):
    """Give every data variable and coordinate of ``ds`` ``long_name`` and ``units`` (CF
    conventions) from ``table`` (``{name: (long_name, units)}``, ``{key}`` in a unit filled
    from ``subs``); names not in the table keep what they have or get their own name and
    ``1``. Returns ``ds``."""
    subs = dict(subs or {})
    for name in [*ds.data_vars, *ds.coords]:
        long, unit = table.get(name, (None, None))
        attrs = ds[name].attrs
        if long is not None:
            attrs["long_name"] = long
            attrs["units"] = unit.format(**subs) if "{" in unit else unit
        attrs.setdefault("long_name", str(name))
        attrs.setdefault("units", "1")
    return ds


def trajectories_dataset(traj: Mapping[str, np.ndarray], *, channels: Sequence[str],
                         coords: Sequence[str], seeds: Sequence[int], ok: np.ndarray,
                         scenario_toml: str, summary: Mapping[str, Any] | None = None,
                         units: Sequence[str] | None = None):
    """``xarray.Dataset`` of recorded trajectories with dims (realisation, time, ...); every
    variable and coordinate has ``long_name`` and ``units`` (``units``: those of the
    coordinates, e.g. ``("m", "m", "rad")``)."""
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
               "Conventions": "CF-1.8"},
    )
    if units is not None:
        u = list(units)
        force = [_force_unit(x) for x in u]
        describe(ds, TRAJECTORY_ATTRS, {"coord": _joined(u), "force": _joined(force),
                                        "state": _joined(u + [f"{x}/s" for x in u])})
    else:
        describe(ds, TRAJECTORY_ATTRS, {"coord": "unit of q", "force": "N or N m",
                                        "state": "units of q and q'"})
    return ds


def save_dataset(ds, path: str | Path) -> Path:
    """Write an ``xarray.Dataset`` as NetCDF (h5netcdf engine); returns the path.

    The file is written under a unique temporary name beside its target and renamed over it,
    so a reader never sees half a file, a leftover temporary of an earlier run is never in
    the way, and only a regular file (or nothing) is replaced: a device, FIFO, folder or a
    symlink to one at ``path`` is refused (:func:`jaxftc.inputs.output_target`), a symlink to
    a file has its target replaced."""
    from jaxftc import inputs

    path = Path(path)
    target = inputs.output_target(path, "output")
    target.parent.mkdir(parents=True, exist_ok=True)
    write_via_temp(target, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"))
    return path


def write_via_temp(target: Path, write) -> None:
    """``write(tmp)`` to a unique temporary file beside ``target`` (``tempfile.mkstemp`` in
    its folder), then rename it over ``target``; the temporary is removed on failure."""
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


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
