"""The input of every measure: particles and contacts at T instants (:class:`Frames`).

:func:`frames` turns whatever a user holds -- a :class:`~jaxdem.State`, a
:class:`~jaxdem.SimState` (with its :class:`~jaxdem.System`), a recorded
:class:`~jaxdem.Trajectory`, an xarray Dataset from :func:`jaxdem.io.to_dataset`
or a results file -- into one host-side layout, always with a leading time
axis (a single state is one frame, and measures of it drop the time axis):

* particles: ``position`` (T, N, dim), ``radius`` (N,);
* particle contacts in the runner's per-slot layout: ``contact_index`` (T, N, K)
  (neighbour j of particle i in slot k, -1 = empty), ``contact_overlap``
  (T, N, K) and ``contact_force`` (T, N, K, dim), the force *on i from j*.
  Each pair appears twice (row i and row j); :attr:`Frames.unique` selects
  each contact once (i < j). A slot is a contact only if its overlap is > 0;
* wall contacts: ``wall_overlap`` (T, N, W), ``wall_contact_force``
  (T, N, W, dim) the force on the particle, ``wall_normal`` (W, dim) the
  inward normals, ``wall_point`` (T, W, dim) a point on each plane.

Geometry of a contact (as in :mod:`jaxdem.contact.geometry`): branch vector
l = x_j - x_i (O'Sullivan 2011, §1.5), normal n = l / |l|, the contact point
at a_i = (d^2 + R_i^2 - R_j^2) / (2 d) from i's centre (centre of the overlap
lens); against a wall at distance s from the centre, the contact point is at
s along minus the wall's inward normal (s = R - delta).

Everything here is NumPy on the host (the kernels the measures call also run
under ``jit`` on JAX arrays; see :mod:`jaxdem.analysis._tensor`).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import xarray as xr

SPATIAL = ("x", "y", "z")


@dataclasses.dataclass(eq=False)
class Frames:
    """Particles and contacts at T instants (NumPy arrays, leading time axis).

    Attributes:
      time: (T,) [s].
      position: (T, N, dim) [m].
      radius: (N,) [m].
      contact_index: (T, N, K) int, neighbour of i in slot k or -1; ``None`` if not recorded.
      contact_overlap: (T, N, K) [m], zero where there is no contact.
      contact_force: (T, N, K, dim) force on i from j [N], or ``None`` (geometry only).
      contact_normal_force: (T, N, K) signed normal force (positive = repulsive) [N], or ``None``.
      wall_overlap: (T, N, W) [m] or ``None``.
      wall_contact_force: (T, N, W, dim) force of wall w on particle i [N] or ``None``.
      wall_force: (T, W, dim) force of the particles on each wall [N] or ``None``.
      wall_normal: (W, dim) inward unit normals or ``None``.
      wall_point: (T, W, dim) a point of each plane [m] or ``None`` (walls moved and were not recorded).
      velocity: (T, N, dim) [m/s] or ``None``.
      angular_velocity: (T, N, 1 or 3) [rad/s] or ``None``.
      thickness: 2D only: disk thickness [m] that turns areas into volumes; ``None``
        reports 2D stresses per unit thickness (N/m) and areas in m^2.
      period: (dim,) period of a periodic cell along each axis (0 = not periodic), or ``None``.
      single: the frames came from one state; measures drop the time axis.
    """

    time: np.ndarray
    position: np.ndarray
    radius: np.ndarray
    contact_index: np.ndarray | None = None
    contact_overlap: np.ndarray | None = None
    contact_force: np.ndarray | None = None
    contact_normal_force: np.ndarray | None = None
    wall_overlap: np.ndarray | None = None
    wall_contact_force: np.ndarray | None = None
    wall_force: np.ndarray | None = None
    wall_normal: np.ndarray | None = None
    wall_point: np.ndarray | None = None
    velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    thickness: float | None = None
    period: np.ndarray | None = None
    single: bool = False

    def __post_init__(self):
        self.position = np.asarray(self.position, dtype=float)
        if self.position.ndim != 3 or self.position.shape[-1] not in (2, 3):
            raise ValueError(f"Frames.position must have shape (T, N, 2 or 3); got {self.position.shape}")
        t, n, dim = self.position.shape
        self.time = np.broadcast_to(np.asarray(self.time, dtype=float), (t,))
        self.radius = np.broadcast_to(np.asarray(self.radius, dtype=float), (n,))
        if np.any(~(self.radius > 0)):
            raise ValueError("Frames.radius must be > 0 m for every particle")
        if self.thickness is not None and (dim != 2 or not self.thickness > 0):
            raise ValueError(f"thickness applies to 2D only and must be > 0 m; got {self.thickness} in {dim}D")
        if self.contact_index is not None:
            index = np.asarray(self.contact_index)
            if index.dtype.kind == "f":  # read from a file whose fill values xarray decoded to NaN
                index = np.where(np.isfinite(index), index, -1)
            self.contact_index = index.astype(np.int64)
            if self.contact_index.shape[:2] != (t, n) or self.contact_index.ndim != 3:
                raise ValueError(f"contact_index must have shape (T, N, K) = ({t}, {n}, K); got {self.contact_index.shape}")
            if self.contact_overlap is None:
                raise ValueError("contact_overlap is required with contact_index (a slot is a contact where it is > 0)")
        if self.period is not None:
            self.period = np.broadcast_to(np.asarray(self.period, dtype=float), (dim,))

    # ---- sizes -----------------------------------------------------------
    @property
    def dim(self) -> int:
        return self.position.shape[-1]

    @property
    def count(self) -> int:
        return self.position.shape[1]

    @property
    def frames(self) -> int:
        return self.position.shape[0]

    @property
    def spatial(self) -> list[str]:
        return list(SPATIAL[: self.dim])

    # ---- particle contacts ---------------------------------------------------
    def _need_contacts(self):
        if self.contact_index is None:
            raise ValueError("these frames have no particle contacts: record 'contacts' (jaxdem.run(..., record=('position', 'contacts')))")

    def _need_forces(self):
        self._need_contacts()
        if self.contact_force is None:
            raise ValueError("these frames have contact geometry but no forces: build them from a SimState/State with its System")

    @functools.cached_property
    def neighbour(self) -> np.ndarray:
        """(T, N, K) neighbour index with empty slots pointing at 0 (use with :attr:`in_contact`)."""
        self._need_contacts()
        return np.where(self.contact_index >= 0, self.contact_index, 0)

    @functools.cached_property
    def in_contact(self) -> np.ndarray:
        """(T, N, K) bool: the slot holds a contact (a listed neighbour with positive overlap)."""
        self._need_contacts()
        return (self.contact_index >= 0) & (self.contact_overlap > 0)

    @functools.cached_property
    def unique(self) -> np.ndarray:
        """(T, N, K) bool: each contact once, in the row of its lower index (i < j)."""
        return self.in_contact & (self.contact_index > np.arange(self.count)[None, :, None])

    def gather(self, per_particle: np.ndarray) -> np.ndarray:
        """Values of the neighbour in each slot: (T, N, ...) -> (T, N, K, ...)."""
        per_particle = np.asarray(per_particle)
        if per_particle.ndim == 1:  # constant per particle
            return per_particle[self.neighbour]
        t = np.arange(self.frames)[:, None, None]
        return per_particle[t, self.neighbour]

    @functools.cached_property
    def branch(self) -> np.ndarray:
        """(T, N, K, dim) branch vectors l = x_j - x_i [m] (minimum image in a periodic cell)."""
        l = self.gather(self.position) - self.position[:, :, None, :]
        if self.period is not None:
            periodic = self.period > 0
            p = np.where(periodic, self.period, 1.0)
            l = l - np.where(periodic, p * np.round(l / p), 0.0)
        return l

    @functools.cached_property
    def distance(self) -> np.ndarray:
        """(T, N, K) centre distance |l| (1 where the slot is empty, to keep divisions finite)."""
        d = np.linalg.norm(self.branch, axis=-1)
        return np.where(self.in_contact, d, 1.0)

    @functools.cached_property
    def normal(self) -> np.ndarray:
        """(T, N, K, dim) unit contact normals n = l / |l| (from i towards j)."""
        return self.branch / self.distance[..., None]

    @functools.cached_property
    def arm(self) -> np.ndarray:
        """(T, N, K) distance from i's centre to the contact point, (d^2 + R_i^2 - R_j^2) / (2 d)."""
        ri = self.radius[None, :, None]
        rj = self.gather(self.radius)
        d = self.distance
        return (d * d + ri * ri - rj * rj) / (2 * d)

    @functools.cached_property
    def normal_force(self) -> np.ndarray:
        """(T, N, K) normal force magnitude, positive when repulsive [N]."""
        self._need_forces()
        if self.contact_normal_force is not None:
            return np.asarray(self.contact_normal_force)
        return -np.einsum("tnkd,tnkd->tnk", self.contact_force, self.normal)

    # ---- wall contacts --------------------------------------------------------
    @property
    def has_walls(self) -> bool:
        return self.wall_overlap is not None

    @functools.cached_property
    def wall_in_contact(self) -> np.ndarray:
        """(T, N, W) bool."""
        if not self.has_walls:
            return np.zeros((self.frames, self.count, 0), bool)
        return self.wall_overlap > 0

    @functools.cached_property
    def wall_lever(self) -> np.ndarray:
        """(T, N, W, dim) vector from the particle's centre to its contact point on wall w [m]."""
        if not self.has_walls:
            return np.zeros((self.frames, self.count, 0, self.dim))
        if self.wall_normal is None:
            raise ValueError("these frames have wall contacts but no wall normals (pass walls= to analysis.frames)")
        s = self.radius[None, :, None] - self.wall_overlap
        return -s[..., None] * self.wall_normal[None, None]

    def wall_points(self) -> np.ndarray:
        """(T, W, dim) a point of each plane; raises if the walls moved and were not recorded."""
        if self.wall_point is None or self.wall_normal is None:
            raise ValueError("wall positions are unknown: record 'wall_position' (and keep the State's walls) for boundary measures")
        return self.wall_point

    # ---- volumes and output ------------------------------------------------------
    @property
    def volume_units(self) -> str:
        return "m^2" if self.dim == 2 and self.thickness is None else "m^3"

    @property
    def stress_units(self) -> str:
        return "N/m" if self.dim == 2 and self.thickness is None else "Pa"

    def measure(self, extent) -> np.ndarray:
        """Volume of a region from its extents (..., dim): product, times the thickness in 2D."""
        v = np.prod(np.asarray(extent, dtype=float), axis=-1)
        return v * (self.thickness or 1.0) if self.dim == 2 else v

    @functools.cached_property
    def particle_volume(self) -> np.ndarray:
        """(N,) disk area pi R^2 (times the thickness, if given) in 2D; 4/3 pi R^3 in 3D."""
        r = self.radius
        return np.pi * r**2 * (self.thickness or 1.0) if self.dim == 2 else 4.0 / 3.0 * np.pi * r**3

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, dim) lower and upper corners of the box bounded by axis-aligned walls (box_walls)."""
        if self.wall_normal is None:
            raise ValueError("the sample has no walls to bound it: give the region (lower, upper) or the volume explicitly")
        points, normals = self.wall_points(), self.wall_normal
        lower = np.full((self.frames, self.dim), np.nan)
        upper = np.full((self.frames, self.dim), np.nan)
        for w, n in enumerate(normals):
            axis = int(np.argmax(np.abs(n)))
            if not np.isclose(abs(n[axis]), 1.0):
                continue
            (lower if n[axis] > 0 else upper)[:, axis] = points[:, w, axis]
        if np.isnan(lower).any() or np.isnan(upper).any():
            raise ValueError("the walls do not bound an axis-aligned box on every axis: give the region (lower, upper) explicitly")
        return lower, upper

    def dataset(self, variables: dict, attrs: dict | None = None) -> xr.Dataset:
        """Dataset of ``name -> (dims, values, units)`` with time and spatial coordinates.

        Dimensions named "i"/"j" are tensor components (coordinates x, y, z);
        from a single state the time axis is dropped.
        """
        data = {}
        for name, (dims, values, units) in variables.items():
            da = xr.DataArray(np.asarray(values), dims=dims)
            if units is not None:
                da.attrs["units"] = units
            data[name] = da
        ds = xr.Dataset(data, attrs=attrs or {})
        coords = {d: self.spatial for d in ("i", "j", "spatial") if d in ds.dims}
        if "time" in ds.dims:
            coords["time"] = self.time
        ds = ds.assign_coords(coords)
        if "time" in ds.coords:
            ds["time"].attrs["units"] = "s"
        if self.single and "time" in ds.dims:
            ds = ds.isel(time=0)
        return ds


# ----------------------------------------------------------------------------
# constructors


def frames(source, state=None, system=None, *, walls=None, thickness: float | None = None, period=None) -> Frames:
    """Frames from a state, a trajectory, a Dataset or a results file.

    ``frames(traj, state)``, ``frames(sim, system)``, ``frames(state, system=system)``,
    ``frames(ds)``, ``frames("results.h5")``.

    Args:
      source: one of
        * :class:`Frames` (returned as is);
        * :class:`~jaxdem.SimState` with ``system``: contacts and forces as the
          engine computes them, tangential history included;
        * :class:`~jaxdem.State` with ``system``: forces with zero tangential
          history (a fresh state has none); without ``system``: contact
          geometry only (fabric, coordination, porosity; no stresses);
        * :class:`~jaxdem.Trajectory` with ``state`` (radii and walls; any
          state of the run): whatever was recorded -- ``position`` always,
          ``contacts``, ``wall_position``, ``wall_force``, velocities;
        * an xarray Dataset from :func:`jaxdem.io.to_dataset` or a path to a results file.
      walls: :class:`~jaxdem.Planes` overriding the walls of ``state`` (e.g. for a
        Dataset written without wall normals).
      thickness: 2D disk thickness [m]; turns 2D areas into volumes (stresses in Pa).
      period: (dim,) periodic cell lengths (0 = not periodic) for minimum-image branch vectors.
    """
    from ..simulate import SimState, System, Trajectory
    from ..state import State

    if isinstance(state, System):  # frames(sim, system)
        state, system = None, state
    extra = {"thickness": thickness, "period": period}
    if isinstance(source, Frames):
        return source
    if isinstance(source, (str, Path)):
        from ..io import open as open_results

        with open_results(source) as ds:
            return _from_dataset(ds.load(), walls, extra)
    if isinstance(source, xr.Dataset):
        return _from_dataset(source, walls, extra)
    if isinstance(source, SimState):
        if system is None:
            raise ValueError("frames(SimState) needs the System (its contact model) to compute the contact forces")
        from ..simulate import slot_history, wall_slot_history

        return _from_engine(system, source.state, source.neighbours.idx, slot_history(source), wall_slot_history(source), float(source.time), walls,
                            extra)
    if isinstance(source, State):
        if system is None:
            return _from_geometry(source, walls, extra)
        from ..neighbours import NeighbourSearch

        idx = NeighbourSearch.for_particles(source.position, source.radius).allocate(source.position).idx
        hist = np.zeros(idx.shape + (source.dim,))
        wall_hist = None if source.walls is None else np.zeros((source.count, source.walls.count, source.dim))
        return _from_engine(system, source, idx, hist, wall_hist, 0.0, walls, extra)
    if isinstance(source, Trajectory):
        if state is None:
            raise ValueError("frames(Trajectory) needs a State of the run (for the radii and walls): frames(traj, state)")
        return _from_records(source.time, dict(source.fields), np.asarray(state.radius), walls if walls is not None else state.walls, extra)
    raise TypeError(f"frames: cannot read {type(source).__name__}; expected State, SimState, Trajectory, xarray.Dataset, a path or Frames")


def _planes(walls):
    if walls is None:
        return None, None, False
    point, normal, velocity = (np.asarray(a, dtype=float) for a in (walls.point, walls.normal, walls.velocity))
    return point, normal, bool(np.any(velocity != 0))


def _from_records(time, fields: dict, radius, walls, extra) -> Frames:
    if "position" not in fields:
        raise ValueError("the records have no 'position': record it (jaxdem.run(..., record=('position', ...)))")
    time = np.asarray(time, dtype=float)
    point, normal, moving = _planes(walls)
    wall_point = fields.get("wall_position")
    if wall_point is None and point is not None and not moving:
        wall_point = np.broadcast_to(point, (len(time),) + point.shape)
    get = lambda name: None if fields.get(name) is None else np.asarray(fields[name])
    return Frames(
        time, get("position"), radius, get("contact_index"), get("contact_overlap"), get("contact_force"), get("contact_normal_force"),
        get("wall_overlap"), get("wall_contact_force"), get("wall_force"), normal,
        None if wall_point is None else np.asarray(wall_point, dtype=float), get("velocity"), get("angular_velocity"), **extra,
    )


def _from_dataset(ds: xr.Dataset, walls, extra) -> Frames:
    fields = {name: ds[name].values for name in ds.data_vars if "time" in ds[name].dims}
    if walls is None and "wall_normal" in ds:
        from ..state import Planes

        point = ds["wall_point"].values if "wall_point" in ds else np.zeros_like(ds["wall_normal"].values)
        velocity = ds["wall_velocity"].values if "wall_velocity" in ds else None
        walls = Planes.create(point, ds["wall_normal"].values, velocity)
    time = ds["time"].values if "time" in ds.coords else np.zeros(len(ds["position"]))
    return _from_records(time, fields, ds["radius"].values, walls, extra)


def _from_engine(system, state, idx, history, wall_history, time, walls, extra) -> Frames:
    import jax

    from ..forces import interactions

    inter = jax.jit(interactions)(system, state, idx, history, wall_history, 0.0)
    idx = np.asarray(idx)
    n = state.count
    fields = {
        "position": np.asarray(state.position)[None],
        "contact_index": np.where(idx < n, idx, -1)[None],
        "contact_overlap": np.asarray(inter.particle.overlap)[None],
        "contact_force": np.asarray(inter.particle.force)[None],
        "contact_normal_force": np.asarray(inter.particle.normal_force)[None],
        "velocity": np.asarray(state.velocity)[None],
        "angular_velocity": np.asarray(state.angular_velocity)[None],
    }
    if inter.wall is not None:
        fields.update(wall_overlap=np.asarray(inter.wall.overlap)[None], wall_contact_force=np.asarray(inter.wall.force)[None],
                      wall_force=np.asarray(inter.wall_force)[None])
    walls = walls if walls is not None else state.walls
    if walls is not None:
        fields["wall_position"] = np.asarray(walls.point)[None]
    out = _from_records([time], fields, np.asarray(state.radius), walls, extra)
    out.single = True
    return out


def _from_geometry(state, walls, extra) -> Frames:
    """Contacts of a bare State from its geometry (k-d tree): overlaps, no forces."""
    from scipy.spatial import cKDTree

    x = np.asarray(state.position, dtype=float)
    r = np.asarray(state.radius, dtype=float)
    n = len(x)
    pairs = cKDTree(x).query_pairs(2.0 * r.max(), output_type="ndarray")
    overlap = r[pairs[:, 0]] + r[pairs[:, 1]] - np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1) if len(pairs) else np.zeros(0)
    pairs, overlap = pairs[overlap > 0], overlap[overlap > 0]
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(int)
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(int)
    ov = np.concatenate([overlap, overlap])
    index, over = slots(rows, cols, ov, n)
    fields = {"position": x[None], "contact_index": index[None], "contact_overlap": over[None]}
    walls = walls if walls is not None else state.walls
    if walls is not None:
        s = np.einsum("nwd,wd->nw", x[:, None] - np.asarray(walls.point)[None], np.asarray(walls.normal))
        fields["wall_overlap"] = np.maximum(r[:, None] - s, 0.0)[None]
        fields["wall_position"] = np.asarray(walls.point)[None]
    out = _from_records([0.0], fields, r, walls, extra)
    out.single = True
    return out


def slots(rows, cols, values, n: int):
    """Pack a list of directed pairs (row, col, value) into the (N, K) slot layout (-1 / 0 padded)."""
    order = np.lexsort((cols, rows))
    rows, cols, values = rows[order], cols[order], values[order]
    counts = np.bincount(rows, minlength=n)
    k = max(int(counts.max()) if len(counts) else 0, 1)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(rows)) - start[rows]
    index = np.full((n, k), -1, dtype=np.int64)
    out = np.zeros((n, k) + np.shape(values)[1:])
    index[rows, slot] = cols
    out[rows, slot] = values
    return index, out
