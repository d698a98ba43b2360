"""Results as labelled datasets (xarray, NetCDF via h5netcdf) and JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc import __version__


def jsonable(v: Any) -> Any:
    """Convert NumPy scalars/arrays (and inf/NaN) into JSON-safe Python values."""
    if isinstance(v, Mapping):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return v


def dumps(obj: Any) -> str:
    """JSON text of ``obj`` after :func:`jsonable`."""
    return json.dumps(jsonable(obj), indent=2)


def trajectories_dataset(traj: Mapping[str, np.ndarray], *, channels: Sequence[str],
                         coords: Sequence[str], seeds: Sequence[int], ok: np.ndarray,
                         scenario_toml: str, summary: Mapping[str, Any] | None = None):
    """``xarray.Dataset`` of recorded trajectories with dims (realisation, time, ...)."""
    import xarray as xr

    t = np.asarray(traj["t"])[0, :, 0]
    m = len(coords)
    dims = {"e": "coord", "xd": "coord", "tau": "input", "fa": "actuator", "fa_hat": "actuator",
            "fa_err": "actuator", "rfa": "actuator", "dc": "input", "fs": "sensor_fault",
            "fs_hat": "sensor_fault", "fs_err": "sensor_fault", "rfs": "sensor_fault",
            "x": "state", "x_hat": "state"}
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
               "summary_json": json.dumps(jsonable(summary or {}))},
    )
    return ds


def save_dataset(ds, path: str | Path) -> Path:
    """Write an ``xarray.Dataset`` as NetCDF (h5netcdf engine); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path, engine="h5netcdf")
    return path
