"""Specimens to and from the project's results-file format (a one-record jaxdem file).

A saved specimen opens with ``xarray.open_dataset`` / :func:`jaxdem.open` like any
results file, and a config can start from it (``particles.kind = "file"``).
"""

from __future__ import annotations

import json

import numpy as np

from .. import io
from ..simulate import Trajectory
from ..state import Planes, State


def save(path, state: State, attrs: dict | None = None):
    """Write ``state`` (positions, velocities, spins, radii, masses, materials, walls) as one record."""
    fields = {name: np.asarray(getattr(state, name))[None] for name in ("position", "velocity", "angular_velocity")}
    if state.walls is not None:
        fields["wall_position"] = np.asarray(state.walls.point)[None]
    traj = Trajectory(np.zeros(1), np.zeros(1, np.int64), fields)
    meta = {"specimen": json.dumps({"inertia": np.asarray(state.inertia).tolist(), "driven": np.asarray(state.driven).tolist()}),
            **(attrs or {})}
    return io.write(io.to_dataset(traj, state, attrs=meta), path)


def load(path, materials=None) -> State:
    """The specimen saved in ``path`` as a :class:`~jaxdem.state.State` (the masses, inertias and walls as saved).

    ``materials`` is only used to check that the saved material indices exist in the table you will run with.
    """
    with io.open(path) as ds:
        frame = ds.isel(time=-1)
        walls = None
        if "wall_normal" in ds:
            walls = Planes.create(frame["wall_position"].values if "wall_position" in frame else ds["wall_point"].values,
                                  ds["wall_normal"].values, ds["wall_velocity"].values)
        extra = json.loads(ds.attrs["specimen"]) if "specimen" in ds.attrs else None
        material = ds["material"].values.astype(np.int32)
        if materials is not None and material.size and material.max() >= materials.count:
            raise ValueError(f"{path}: particles use material {int(material.max())} but the table has {materials.count}")
        position = frame["position"].values
        n, dim = position.shape
        rot = 1 if dim == 2 else 3
        inertia = np.asarray(extra["inertia"]) if extra else 0.4 * ds["mass"].values * ds["radius"].values ** 2
        driven = np.asarray(extra["driven"], bool) if extra else np.zeros(n, bool)
        state = State(position, frame["velocity"].values, frame["angular_velocity"].values if "angular_velocity" in frame else np.zeros((n, rot)),
                      np.zeros_like(position), np.zeros((n, rot)), ds["radius"].values, ds["mass"].values, inertia, material, driven, walls)
    import jax.numpy as jnp
    import jax

    state = jax.tree.map(jnp.asarray, state)
    state.validate()
    return state
