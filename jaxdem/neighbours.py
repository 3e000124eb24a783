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


NeighbourList = Any  # jax_md.partition.NeighborList or AllPairs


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
    """

    cutoff: float
    skin: float
    capacity_multiplier: float = 1.25
    brute_force: bool = False
    box: Any = None
    _fns: Any = dataclasses.field(default=None, compare=False, repr=False)

    @classmethod
    def for_particles(cls, position, radius, skin: float | None = None, capacity_multiplier: float = 1.25, brute_force: bool = False, box=None):
        """A search sized for these radii; default skin 0.2 R_max (as in the settle benchmark)."""
        radius = np.asarray(radius)
        r_max = float(radius.max())
        skin = 0.2 * r_max if skin is None else float(skin)
        if skin <= 0:
            raise ValueError(f"skin must be > 0 m; got {skin}")
        if capacity_multiplier < 1:
            raise ValueError(f"capacity_multiplier must be >= 1; got {capacity_multiplier}")
        if box is None:
            pos = np.asarray(position)
            box = np.maximum(pos.max(0) - pos.min(0), 0) + 2 * r_max + skin
        box = np.asarray(box, dtype=float)
        disp, _ = space.free()
        fns = partition.neighbor_list(
            disp, jnp.asarray(box), 2 * r_max, dr_threshold=skin, capacity_multiplier=capacity_multiplier, format=partition.Dense
        )
        return cls(2 * r_max, skin, capacity_multiplier, brute_force, tuple(box.tolist()), fns)

    def allocate(self, position: Array, extra_capacity: int = 0) -> NeighbourList:
        if self.brute_force:
            return AllPairs.allocate(position)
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


def update(nbrs: NeighbourList, position: Array, history: Array):
    """Update the list for ``position`` and remap ``history`` if it was rebuilt."""
    new = nbrs.update(position)
    if isinstance(nbrs, AllPairs):
        return new, history
    history = jax.lax.cond(rebuilt(nbrs, new), lambda h: remap_history(nbrs.idx, new.idx, h), lambda h: h, history)
    return new, history
