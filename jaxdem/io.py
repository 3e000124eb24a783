"""Results files: netCDF-4/HDF5 that ``xarray.open_dataset`` reads, written as the run goes.

Layout (root group, netCDF conventions through h5netcdf): dimensions ``time``
(unlimited), ``particle``, ``spatial``, ``rotation``, ``wall`` and ``contact``
(the contact slots of each particle = its neighbour-list slots; unlimited: the list may grow); one variable per recorded
field with its units as an attribute; ``radius``, ``mass``, ``material`` per
particle; global attributes ``jaxdem_version``, ``git_revision``, ``config``
(the full run config as JSON) and any run parameters. The group
``checkpoint`` (plain HDF5, ignored by xarray) holds the complete
:class:`~jaxdem.simulate.SimState` after the last written chunk, for
``jaxdem resume``.

**Crash safety.** :class:`ResultsWriter` creates every dataset up front and then
switches the file to HDF5 single-writer/multiple-reader (SWMR) mode, in which
the library orders its writes so that the file is consistent at every moment.
Each chunk is appended and flushed, then the checkpoint is written into the
slot not in use and only then marked valid. A run killed at any moment
(SIGKILL included) leaves a file holding every completed chunk and a checkpoint
that matches one of them. A killed file still carries HDF5's "open for writing"
flag, which plain ``xarray.open_dataset`` refuses; :func:`open` reads it in SWMR
mode, and :func:`ResultsWriter.resume` rewrites it into a clean file.

All host-side: nothing here runs under ``jit``.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
import xarray as xr

from . import __version__

UNITS = {
    "position": "m", "velocity": "m/s", "angular_velocity": "rad/s", "force": "N", "torque": "N m",
    "wall_force": "N", "wall_position": "m", "wall_point": "m", "wall_velocity": "m/s", "radius": "m", "mass": "kg", "time": "s",
    "contact_overlap": "m", "contact_normal_force": "N", "contact_force": "N", "wall_overlap": "m", "wall_contact_force": "N",
}


def _units(name: str) -> str | None:
    return UNITS.get(name, "J" if name.startswith("energy_") else None)


def _dims(name: str, ndim: int, last: int | None = None) -> tuple[str, ...]:
    """netCDF dimensions of a recorded field (leading ``time`` axis included; ``last``: its last axis' length)."""
    if name == "orientation":  # 2D: the angle about z (the 'rotation' axis); 3D: a quaternion (w, x, y, z)
        return ("time", "particle", "rotation" if last == 1 else "quaternion")
    if name in ("position", "velocity", "force"):
        return ("time", "particle", "spatial")
    if name in ("angular_velocity", "torque"):
        return ("time", "particle", "rotation")
    if name in ("wall_force", "wall_position"):
        return ("time", "wall", "spatial")
    if name.startswith("energy_"):
        return ("time",)
    if name.startswith("contact_"):
        return ("time", "particle", "contact") + (("spatial",) if ndim == 4 else ())
    if name.startswith("wall_"):
        return ("time", "particle", "wall") + (("spatial",) if ndim == 4 else ())
    return ("time",) + tuple(f"{name}_{k}" for k in range(ndim - 1))


def _labels(dim: int) -> tuple[list[str], list[str]]:
    return ["x", "y", "z"][:dim], (["z"] if dim == 2 else ["x", "y", "z"])


def git_revision() -> str:
    """The git revision of the jaxdem source tree, or 'unknown' (an installed copy)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=False)
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _attr(value):
    return value if isinstance(value, (str, int, float)) else json.dumps(value)


def to_dataset(traj, state, attrs: dict | None = None) -> xr.Dataset:
    """Records of a run (and the particles' constant properties) as a Dataset."""
    spatial, rotation = _labels(state.dim)
    data = {
        "radius": (("particle",), np.asarray(state.radius)),
        "mass": (("particle",), np.asarray(state.mass)),
        "material": (("particle",), np.asarray(state.material)),
    }
    data.update({name: (("wall", "spatial"), value) for name, value in _wall_geometry(state).items()})
    for name, value in traj.fields.items():
        value = np.asarray(value)
        data[name] = (_dims(name, value.ndim, value.shape[-1]), value)
    coords = {"time": np.asarray(traj.time), "step": ("time", np.asarray(traj.step)), "spatial": spatial, "rotation": rotation}
    if "quaternion" in sum((d for d, _ in data.values()), ()):
        coords["quaternion"] = ["w", "x", "y", "z"]
    ds = xr.Dataset(data, coords=coords)
    for name in ds.variables:
        unit = _units(str(name))
        if unit:
            ds[name].attrs["units"] = unit
    ds.attrs.update({"jaxdem_version": __version__, **{k: _attr(v) for k, v in (attrs or {}).items()}})
    return ds


def write(ds: xr.Dataset, path) -> Path:
    """Write a whole Dataset at once (see :class:`ResultsWriter` for writing as a run goes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _was_killed(exc: OSError) -> bool:
    return "already open for write" in str(exc)


def _h5(path, mode: str = "r") -> h5py.File:
    """Open a results file with h5py: a killed run's file in SWMR-read mode; a clear
    error if this process already holds it open in another mode (an open Dataset)."""
    try:
        try:
            return h5py.File(path, mode, libver="latest") if mode != "r" else h5py.File(path, "r")
        except OSError as exc:
            if mode != "r" or not _was_killed(exc):
                raise
        return h5py.File(path, "r", swmr=True)
    except OSError as exc:
        if not _was_killed(exc) and "already open" in str(exc):
            raise OSError(f"{path} is already open in this process (an xarray Dataset from jaxdem.open?); "
                          "close it (ds.close()) before resuming or inspecting the run") from exc
        raise


def open(path) -> xr.Dataset:
    """Open a jaxdem results file as an xarray Dataset (also a file whose run was killed)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such results file: {path}")
    try:
        return xr.open_dataset(path, engine="h5netcdf")
    except OSError as exc:
        if not _was_killed(exc):
            raise
    return xr.open_dataset(h5py.File(path, "r", swmr=True), engine="h5netcdf")


# ----------------------------------------------------------------------------
# checkpoints: a SimState as plain HDF5 datasets


def _leaves(sim) -> dict[str, np.ndarray]:
    import jax

    flat, _ = jax.tree_util.tree_flatten_with_path(sim)
    return {jax.tree_util.keystr(path).lstrip(".").replace(".", "/"): np.asarray(leaf) for path, leaf in flat}


def _static(sim) -> np.ndarray:
    """Shape-fixing static fields of the neighbour list, -1 where absent.

    A :class:`~jaxdem.neighbours.CellList`: its cell capacity and grid (both change
    when the runner reallocates); a jax-md list: max_occupancy and cell_list_capacity.
    """
    n = sim.neighbours
    if hasattr(n, "cell_capacity"):
        return np.array([n.cell_capacity, *n.grid], np.int64)
    return np.array([getattr(n, "max_occupancy", -1) or -1, getattr(n, "cell_list_capacity", -1) or -1], np.int64)


def restore(template, arrays: dict[str, np.ndarray], static: np.ndarray):
    """A SimState with the structure of ``template`` (made by :func:`jaxdem.init` for the
    same scene) and the leaves of a checkpoint; the pair table's near part as the checkpoint has it (it depends on
    the backend that allocated the table, so a run can resume on another)."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    nbrs = template.neighbours
    if hasattr(nbrs, "cell_capacity"):
        nbrs = nbrs.replace(cell_capacity=int(static[0]), grid=tuple(int(g) for g in static[1:]))
        template = template.replace(neighbours=nbrs)
    elif hasattr(nbrs, "max_occupancy"):
        nbrs = dataclasses.replace(nbrs, max_occupancy=int(static[0]), cell_list_capacity=None if static[1] < 0 else int(static[1]))
        template = template.replace(neighbours=nbrs)
    table = getattr(template.neighbours, "pairs", None)
    if table is not None:  # a pair table's near part depends on the backend that allocated it: the checkpoint's decides
        from . import neighbours as nl

        if "neighbours/pairs/near" in arrays and table.near is None:
            table = nl.with_near_part(table, arrays["neighbours/pairs/near_reference"], arrays["neighbours/pairs/near_skin"])
            template = template.replace(neighbours=template.neighbours.replace(pairs=table))
        elif "neighbours/pairs/near" not in arrays and table.near is not None:
            template = template.replace(neighbours=nl.without_near_part(template.neighbours))
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    wanted = {jax.tree_util.keystr(path).lstrip(".").replace(".", "/") for path, _ in flat}
    extra = sorted(set(arrays) - wanted)
    if extra:  # e.g. a run with compensated positions restored into a template without them: they would be lost
        raise ValueError(f"checkpoint does not match this scene: it has {extra}, which the template lacks (build the template "
                         "as the run was built: the same laws, energy tracking, compensated positions)")
    leaves = []
    for path, leaf in flat:
        key = jax.tree_util.keystr(path).lstrip(".").replace(".", "/")
        if key not in arrays:
            raise ValueError(f"checkpoint does not match this scene: it has no '{key}'")
        value = arrays[key]
        if value.dtype != np.asarray(leaf).dtype:
            raise ValueError(f"checkpoint does not match this scene: '{key}' is {value.dtype}, the scene has {np.asarray(leaf).dtype} "
                             "(was the run made at another precision?)")
        leaves.append(jnp.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _wall_geometry(state) -> dict:
    """The planes at the start (so that analysis can read wall contacts from the file)."""
    if state.walls is None:
        return {}
    return {f"wall_{k}": np.asarray(getattr(state.walls, k)) for k in ("normal", "point", "velocity")}


def _particles(state) -> dict:
    """What the file stores about the particles (and walls) themselves."""
    return {"radius": np.asarray(state.radius), "mass": np.asarray(state.mass), "material": np.asarray(state.material),
            "dim": state.dim, "walls": 0 if state.walls is None else state.walls.count, "wall_geometry": _wall_geometry(state)}


class ResultsWriter:
    """Append a run's records chunk by chunk, with a checkpoint after each (see module doc).

    Usage::

        writer = ResultsWriter(path, state, attrs={"config": ...})
        jaxdem.run(system, sim, n, record_every=k, record=fields, callback=writer.append)
        writer.close()
    """

    def __init__(self, path, state=None, attrs: dict | None = None, *, particles: dict | None = None):
        self.path = Path(path)
        self.particles = particles if particles is not None else _particles(state)
        self.attrs = {"jaxdem_version": __version__, "git_revision": git_revision(), **(attrs or {})}
        self._file: h5py.File | None = None
        self._fields: list[str] = []

    # -- creation -------------------------------------------------------------
    def _create(self, chunk, leaves: dict[str, np.ndarray]) -> None:
        """Create every dataset (records and both checkpoint slots), then enter SWMR mode."""
        import h5netcdf

        self.path.parent.mkdir(parents=True, exist_ok=True)
        p = self.particles
        spatial, rotation = _labels(p["dim"])
        tmp = self.path.with_name(self.path.name + ".partial")
        with h5netcdf.File(tmp, "w", libver="latest") as f:
            f.dimensions = {"time": None, "particle": len(p["radius"]), "spatial": p["dim"], "rotation": len(rotation), "wall": p["walls"], "contact": None}
            f.create_variable("time", ("time",), np.asarray(chunk.time).dtype, chunks=(1024,)).attrs["units"] = "s"
            f.create_variable("step", ("time",), np.int64, chunks=(1024,))
            f.create_variable("spatial", ("spatial",), data=np.array(spatial, dtype=object), dtype=h5py.string_dtype())
            f.create_variable("rotation", ("rotation",), data=np.array(rotation, dtype=object), dtype=h5py.string_dtype())
            for name in ("radius", "mass", "material"):
                var = f.create_variable(name, ("particle",), data=p[name])
                if _units(name):
                    var.attrs["units"] = _units(name)
            for name, value in p.get("wall_geometry", {}).items():
                var = f.create_variable(name, ("wall", "spatial"), data=value)
                if _units(name):
                    var.attrs["units"] = _units(name)
            if "orientation" in chunk.fields and p["dim"] == 3:
                f.dimensions["quaternion"] = 4
                f.create_variable("quaternion", ("quaternion",), data=np.array(["w", "x", "y", "z"], dtype=object), dtype=h5py.string_dtype())
            for name, value in chunk.fields.items():
                dims = _dims(name, value.ndim, value.shape[-1])
                for k, d in enumerate(dims[1:], 1):
                    if d not in f.dimensions:
                        f.dimensions[d] = value.shape[k]
                var = f.create_variable(name, dims, value.dtype, chunks=(1,) + tuple(max(1, s) for s in value.shape[1:]))
                if _units(name):
                    var.attrs["units"] = _units(name)
            f.attrs.update({k: _attr(v) for k, v in self.attrs.items()})
        with h5py.File(tmp, "r+", libver="latest") as f:
            for slot in ("a", "b"):
                for key, value in leaves.items():
                    f.create_dataset(f"checkpoint/{slot}/{key}", shape=value.shape, dtype=value.dtype,
                                     maxshape=(None,) * value.ndim, chunks=tuple(max(1, s) for s in value.shape) or None)
            f.create_dataset("checkpoint/valid", data=np.array([-1, -1, 0], np.int64))  # slot (0 a, 1 b), step, records
        os.replace(tmp, self.path)
        self._fields = list(chunk.fields)
        self._open()

    def _open(self) -> None:
        self._file = h5py.File(self.path, "r+", libver="latest")
        self._file.swmr_mode = True

    # -- writing --------------------------------------------------------------
    def append(self, chunk, sim) -> None:
        """Append one chunk of records (a :class:`~jaxdem.simulate.Trajectory`), then checkpoint ``sim``."""
        leaves = _leaves(sim)
        leaves["_static"] = _static(sim)
        self._append(chunk, leaves, int(sim.step))

    def _append(self, chunk, leaves: dict[str, np.ndarray], step: int) -> None:
        if self._file is None:
            self._create(chunk, leaves)
        f = self._file
        old, slots = f["time"].shape[0], f["contact"].shape[0]
        grow = max([v.shape[2] for n, v in chunk.fields.items() if n.startswith("contact_")] + [slots])
        if grow > slots:  # the neighbour list was reallocated: widen every per-slot array
            f["contact"].resize((grow,))
            for name in self._fields:
                if name.startswith("contact_"):
                    f[name].resize(grow, axis=2)
                    if name == "contact_index" and old:
                        f[name][:old, :, slots:] = -1
        new = old + len(chunk.time)
        for name in ("time", "step", *self._fields):
            f[name].resize(new, axis=0)
        f["time"][old:] = chunk.time
        f["step"][old:] = chunk.step
        for name in self._fields:
            value = chunk.fields[name]
            if name.startswith("contact_") and value.shape[2] < grow:
                fill = -1 if name == "contact_index" else 0
                value = np.pad(value, [(0, 0), (0, 0), (0, grow - value.shape[2])] + [(0, 0)] * (value.ndim - 3), constant_values=fill)
            f[name][old:] = value
        f.flush()
        self._checkpoint(leaves, step, new)

    def _checkpoint(self, leaves: dict[str, np.ndarray], step: int, records: int) -> None:
        """Write the leaves into the free checkpoint slot, then mark it valid (two flushes)."""
        f = self._file
        slot = "b" if f["checkpoint/valid"][0] == 0 else "a"
        for key, value in leaves.items():
            ds = f[f"checkpoint/{slot}/{key}"]
            if ds.shape != value.shape:
                ds.resize(value.shape)
            ds[...] = value
        f.flush()
        f["checkpoint/valid"][...] = np.array([0 if slot == "a" else 1, step, records], np.int64)
        f.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- resuming -------------------------------------------------------------
    @classmethod
    def resume(cls, path: str | Path, update_attrs: Callable[[dict], dict] | None = None) -> tuple[ResultsWriter, dict, np.ndarray, dict]:
        """Reopen a results file to continue its run.

        Records written after the last valid checkpoint are dropped; a file left
        by a killed run (HDF5's open-for-writing flag still set) is first
        rewritten into a clean one.

        Args:
          path: the results file.
          update_attrs: ``f(attrs) -> dict`` of global attributes to set before
            writing resumes (e.g. a longer plan).
        Returns:
          the writer, the checkpoint's arrays (for :func:`restore`), its static
          neighbour-list fields, and the file's global attributes.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no such results file: {path}")
        try:
            _h5(path, "r+").close()
        except OSError as exc:
            if not _was_killed(exc):
                raise
            _rewrite_clean(path)
        ckpt = read_checkpoint(path)
        if update_attrs is not None:
            new = update_attrs(ckpt["attrs"])
            with _h5(path, "r+") as f:
                f.attrs.update({k: _attr(v) for k, v in new.items()})
            ckpt["attrs"].update(new)
        writer = cls(path, particles=ckpt["particles"], attrs=None)
        writer._fields = ckpt["fields"]
        writer._open()
        for name in ("time", "step", *writer._fields):  # drop records past the checkpoint
            writer._file[name].resize(ckpt["records"], axis=0)
        writer._file.flush()
        return writer, ckpt["arrays"], ckpt["static"], ckpt["attrs"]


def read_checkpoint(path) -> dict:
    """The last valid checkpoint of a results file and what :class:`ResultsWriter` needs to continue it."""
    with _h5(path) as f:
        if "checkpoint" not in f or f["checkpoint/valid"][0] < 0:
            raise ValueError(f"{path}: no checkpoint to resume from (the run wrote no complete chunk)")
        slot, step, records = (int(x) for x in f["checkpoint/valid"][()])
        arrays = {}
        f[f"checkpoint/{'ab'[slot]}"].visititems(lambda key, obj: arrays.__setitem__(key, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        attrs = {k: _plain(v) for k, v in f.attrs.items()}
        fields = [n for n in f if isinstance(f[n], h5py.Dataset) and n not in ("time", "step") and _first_dim_is_time(f, n)]
        particles = {name: f[name][()] for name in ("radius", "mass", "material")}
        particles.update(dim=f["spatial"].shape[0], walls=f["wall"].shape[0] if "wall" in f else 0,
                         wall_geometry={k: f[k][()] for k in ("wall_normal", "wall_point", "wall_velocity") if k in f})
    return {"arrays": arrays, "static": arrays.pop("_static"), "step": step, "records": records, "attrs": attrs,
            "fields": fields, "particles": particles}


def _plain(value):
    """An HDF5 attribute as a Python value (netCDF stores scalars as 1-element arrays)."""
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    elif isinstance(value, np.generic):
        value = value.item()
    return value.decode() if isinstance(value, bytes) else value


def stored_config(path) -> dict | None:
    """The run config stored in a results file (None if it has none)."""
    with _h5(path) as f:
        return json.loads(_plain(f.attrs["config"])) if "config" in f.attrs else None


def _first_dim_is_time(f: h5py.File, name: str) -> bool:
    dims = f[name].dims
    return len(dims) > 0 and len(dims[0]) > 0 and dims[0][0].name == "/time"


def _rewrite_clean(path: Path) -> None:
    """Rewrite a killed run's file (open-for-write flag set) as a clean one, up to its last checkpoint."""
    from .simulate import Trajectory

    ckpt = read_checkpoint(path)
    n = ckpt["records"]
    with _h5(path) as f:
        chunk = Trajectory(f["time"][:n], f["step"][:n], {name: f[name][:n] for name in ckpt["fields"]})
    tmp = path.with_name(path.name + ".repair")
    writer = ResultsWriter(tmp, particles=ckpt["particles"])
    writer.attrs = {k: v for k, v in ckpt["attrs"].items() if not k.startswith("_")}  # not netCDF's own (_NCProperties)
    leaves = dict(ckpt["arrays"], _static=ckpt["static"])
    writer._append(chunk, leaves, ckpt["step"])
    writer.close()
    os.replace(tmp, path)
