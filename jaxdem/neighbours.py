"""Neighbour search (jax-md cell list + Verlet skin) and contact-history remap.

The list is jax-md's dense format: ``idx`` has shape (N, K); row i holds the
indices of the particles within ``2 R_max + skin`` of i when the list was
last built, padded with N. It is a *full* list -- each pair appears in both
rows -- so per-particle sums need no scatter, and the tangential history of
contact (i, j) is stored in i's slot for j (shape (N, K, dim)), as LIGGGHTS
stores it per neighbour.

The list is rebuilt inside ``jit`` (by jax-md) when a particle has moved more
than ``skin / 2`` since the last build; after every rebuild :func:`remap_history`
carries each contact's history into its new slot. Capacity overflow is a flag
(``did_buffer_overflow``): the runner (:mod:`jaxdem.simulate`) reallocates a
larger list on the host and re-runs the chunk.

:class:`AllPairs` is the brute-force reference: every row lists all other
particles, nothing is ever rebuilt.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax_md import partition, space

from ._pytree import pytree_dataclass


@pytree_dataclass
class AllPairs:
    """Brute-force 'neighbour list': row i holds every j != i (O(N^2))."""

    idx: Array
    reference_position: Array

    @classmethod
    def allocate(cls, position: Array) -> "AllPairs":
        n = position.shape[0]
        rows = np.arange(n)[:, None]
        cols = np.arange(n - 1)[None, :]
        idx = cols + (cols >= rows)  # skip the diagonal
        return cls(jnp.asarray(idx, dtype=jnp.int32), position)

    def update(self, position: Array) -> "AllPairs":
        return self

    @property
    def did_buffer_overflow(self) -> Array:
        return jnp.array(False)


@pytree_dataclass
class PeriodicList:
    """A jax-md list built in fractional coordinates of a (deforming) periodic cell.

    jax-md rebuilds when some particle moved skin/2 relative to the cell;
    :func:`update_periodic` also forces a rebuild when the cell itself has
    deformed enough since the last build to bring listed-out pairs into range
    (see there). ``reference_shape`` is the cell shape at that build.
    """

    inner: Any  # jax_md.partition.NeighborList on fractional coordinates
    reference_shape: Array  # (dim, dim) cell shape h at the last build

    @property
    def idx(self) -> Array:
        return self.inner.idx

    @property
    def reference_position(self) -> Array:
        return self.inner.reference_position

    @property
    def did_buffer_overflow(self) -> Array:
        """Overflow of a row or cell, or a cell grid the deformed cell made too fine (reallocate).

        jax-md's MALFORMED_BOX bit is not used: jax-md 0.2.29 sets it for every
        *valid* (upper-triangular) box; :class:`~jaxdem.cell.Cell` validates its
        shape and an upper-triangular L keeps it upper triangular.
        """
        return (self.inner.did_buffer_overflow | self.inner.cell_size_too_small) != 0


NeighbourList = Any  # jax_md.partition.NeighborList, PeriodicList or AllPairs


@dataclasses.dataclass(frozen=True)
class NeighbourSearch:
    """Host-side builder of neighbour lists for one scene.

    Attributes:
      cutoff: interaction range used for the list, 2 R_max [m].
      skin: Verlet skin [m]; the list holds pairs within cutoff + skin and is
        rebuilt when some particle has moved skin / 2.
      capacity_multiplier: head-room on the row length K at allocation.
      brute_force: use :class:`AllPairs` instead of a cell list.
      box: extent of the region for the cell grid (free space: particles
        outside it are still found, the grid wraps).
      periodic: the list is built in the fractional coordinates of a periodic
        :class:`~jaxdem.cell.Cell` (minimum image; ``allocate`` needs the cell).
    """

    cutoff: float
    skin: float
    capacity_multiplier: float = 1.25
    brute_force: bool = False
    box: Any = None
    periodic: bool = False
    _fns: Any = dataclasses.field(default=None, compare=False, repr=False)

    @classmethod
    def for_particles(cls, position, radius, skin: float | None = None, capacity_multiplier: float = 1.25, brute_force: bool = False, box=None, cell=None):
        """A search sized for these radii; default skin 0.2 R_max (as in the settle benchmark).

        With a periodic ``cell`` the list uses jax-md's ``periodic_general``
        space in fractional coordinates (``box`` is then ignored).
        """
        radius = np.asarray(radius)
        r_max = float(radius.max())
        skin = 0.2 * r_max if skin is None else float(skin)
        if skin <= 0:
            raise ValueError(f"skin must be > 0 m; got {skin}")
        if capacity_multiplier < 1:
            raise ValueError(f"capacity_multiplier must be >= 1; got {capacity_multiplier}")
        if cell is not None:
            from .cell import check

            check(cell, 2 * r_max + skin)
            shape = jnp.asarray(cell.shape)
            disp, _ = space.periodic_general(shape, fractional_coordinates=True)
            # no cell list: jax-md 0.2.29's cell list in fractional coordinates misses pairs (measured: 37 of
            # ~400 contacts of a 150-sphere cell with 4 cells per side); candidates are all pairs at a rebuild,
            # pruned to the dense (N, K) list, so a step still costs O(N K)
            fns = partition.neighbor_list(
                disp, shape, 2 * r_max, dr_threshold=skin, capacity_multiplier=capacity_multiplier, format=partition.Dense,
                fractional_coordinates=True, disable_cell_list=True,
            )
            return cls(2 * r_max, skin, capacity_multiplier, brute_force, None, True, fns)
        if box is None:
            pos = np.asarray(position)
            box = np.maximum(pos.max(0) - pos.min(0), 0) + 2 * r_max + skin
        box = np.asarray(box, dtype=float)
        disp, _ = space.free()
        fns = partition.neighbor_list(
            disp, jnp.asarray(box), 2 * r_max, dr_threshold=skin, capacity_multiplier=capacity_multiplier, format=partition.Dense
        )
        return cls(2 * r_max, skin, capacity_multiplier, brute_force, tuple(box.tolist()), False, fns)

    def allocate(self, position: Array, extra_capacity: int = 0, cell=None) -> NeighbourList:
        if self.brute_force:
            return AllPairs.allocate(position)
        if self.periodic:
            if cell is None:
                raise ValueError("this NeighbourSearch is periodic: allocate(position, cell=state.cell)")
            inner = self._fns.allocate(cell.fractional(position), extra_capacity=extra_capacity, box=cell.shape)
            return PeriodicList(inner, cell.shape)
        return self._fns.allocate(position, extra_capacity=extra_capacity)


def rebuilt(old: NeighbourList, new: NeighbourList) -> Array:
    """True if ``new`` was rebuilt (its reference positions moved)."""
    if isinstance(old, AllPairs):
        return jnp.array(False)
    return jnp.any(old.reference_position != new.reference_position)


def remap_history(old_idx: Array, new_idx: Array, history: Array) -> Array:
    """Carry per-slot history from ``old_idx`` to ``new_idx`` (row by row).

    Slot (i, k) of the result holds the history that row i kept for particle
    ``new_idx[i, k]`` in the old list, or zero if that pair was not listed.
    The rows may have different lengths (reallocation).

    Args:
      old_idx: (N, K_old) int, padded with N.
      new_idx: (N, K_new) int, padded with N.
      history: (N, K_old, ...) per-slot history for ``old_idx``.
    Returns:
      (N, K_new, ...) history aligned to ``new_idx``.
    """
    n = old_idx.shape[0]
    if old_idx.shape[1] == 0 or new_idx.shape[1] == 0:
        return jnp.zeros(new_idx.shape + history.shape[2:], history.dtype)
    match = (new_idx[:, :, None] == old_idx[:, None, :]) & (new_idx[:, :, None] < n)
    slot = jnp.argmax(match, axis=2)
    found = jnp.any(match, axis=2)
    moved = jax.vmap(lambda h, s: h[s])(history, slot)
    found = found.reshape(found.shape + (1,) * (history.ndim - 2))
    return jnp.where(found, moved, 0.0)


def update_periodic(nbrs: NeighbourList, position: Array, history: Array, cell, reach: float, skin: float):
    """Update a list in a deforming periodic cell and remap ``history`` if it was rebuilt.

    A pair listed out at the last build was farther than ``reach`` = cutoff +
    skin. Since then its distance can have shrunk by at most
    |u_i| + |u_j| + ||F - I|| reach, with u the fluctuating displacements and
    F = h h_ref^-1 the cell's deformation since the build (||.|| the Frobenius
    norm, which bounds the spectral one). The list is rebuilt when
    2 max|u| + ||F - I|| reach exceeds the skin (jax-md alone only watches u).
    """
    if isinstance(nbrs, AllPairs):
        return nbrs, history
    s = cell.fractional(position)
    inner = nbrs.inner
    du = s - inner.reference_position
    du = (du - jnp.round(du)) @ cell.shape.T
    strain = cell.shape @ jnp.linalg.inv(nbrs.reference_shape) - jnp.eye(cell.dim)
    drift = 2.0 * jnp.sqrt(jnp.max(jnp.sum(du * du, axis=-1))) + jnp.sqrt(jnp.sum(strain * strain)) * reach
    # a reference half a cell away makes jax-md rebuild on this update
    forced = inner.set(reference_position=jnp.where(drift > skin, jnp.mod(inner.reference_position + 0.5, 1.0), inner.reference_position))
    new_inner = forced.update(s, box=cell.shape)
    built = jnp.any(new_inner.reference_position != forced.reference_position)
    new = PeriodicList(new_inner, jnp.where(built, cell.shape, nbrs.reference_shape))
    history = jax.lax.cond(built, lambda h: remap_history(nbrs.idx, new.idx, h), lambda h: h, history)
    return new, history


def update(nbrs: NeighbourList, position: Array, history: Array):
    """Update the list for ``position`` and remap ``history`` if it was rebuilt."""
    new = nbrs.update(position)
    if isinstance(nbrs, AllPairs):
        return new, history
    history = jax.lax.cond(rebuilt(nbrs, new), lambda h: remap_history(nbrs.idx, new.idx, h), lambda h: h, history)
    return new, history
