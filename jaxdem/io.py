"""Results files: an xarray Dataset written as HDF5 (netCDF-4 via h5netcdf).

``xarray.open_dataset(path)`` (or :func:`open`) reads them back. Dimensions
are ``time``, ``particle``, ``spatial`` (and ``rotation``); units are
attributes; the package version and the run parameters are global attributes.
All host-side: nothing here runs under ``jit``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr

from . import __version__

UNITS = {
    "position": "m", "velocity": "m/s", "angular_velocity": "rad/s", "force": "N", "torque": "N m",
    "wall_force": "N", "wall_position": "m", "wall_point": "m", "wall_velocity": "m/s", "radius": "m", "mass": "kg", "time": "s",
}


def to_dataset(traj, state, attrs: dict | None = None) -> xr.Dataset:
    """Records of a run (and the particles' constant properties) as a Dataset."""
    dim = state.dim
    spatial = ["x", "y", "z"][:dim]
    rotation = ["z"] if dim == 2 else ["x", "y", "z"]
    data = {
        "radius": (("particle",), np.asarray(state.radius)),
        "mass": (("particle",), np.asarray(state.mass)),
        "material": (("particle",), np.asarray(state.material)),
    }
    if state.walls is not None:  # plane geometry, so that analysis can read wall contacts from the file
        data.update({f"wall_{k}": (("wall", "spatial"), np.asarray(getattr(state.walls, k))) for k in ("normal", "point", "velocity")})
    for name, value in traj.fields.items():
        value = np.asarray(value)
        if name in ("position", "velocity", "force"):
            dims = ("time", "particle", "spatial")
        elif name in ("angular_velocity", "torque"):
            dims = ("time", "particle", "rotation")
        elif name in ("wall_force", "wall_position"):
            dims = ("time", "wall", "spatial")
        elif name.startswith("energy_"):
            dims = ("time",)
        elif name.startswith("contact_") or name.startswith("wall_"):
            dims = ("time", "particle", "slot" if name.startswith("contact_") else "wall") + (("spatial",) if value.ndim == 4 else ())
        else:
            dims = ("time",) + tuple(f"{name}_{k}" for k in range(value.ndim - 1))
        data[name] = (dims, value)
    ds = xr.Dataset(data, coords={"time": np.asarray(traj.time), "step": ("time", np.asarray(traj.step)), "spatial": spatial, "rotation": rotation})
    for name in ds.variables:
        unit = UNITS.get(str(name), "J" if str(name).startswith("energy_") else None)
        if unit:
            ds[name].attrs["units"] = unit
    ds.attrs.update({"jaxdem_version": __version__, **{k: (json.dumps(v) if not isinstance(v, (str, int, float)) else v) for k, v in (attrs or {}).items()}})
    return ds


def write(ds: xr.Dataset, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def open(path) -> xr.Dataset:  # noqa: A001 - mirrors xarray.open_dataset
    """Open a jaxdem results file as an xarray Dataset."""
    return xr.open_dataset(path, engine="h5netcdf")
