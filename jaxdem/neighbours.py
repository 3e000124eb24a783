"""Neighbour search (sorted cell grid + Verlet skin) and contact-history remap.

Every list has jax-md's dense format: ``idx`` has shape (N, K); row i holds the
indices of the particles within ``reach = 2 R_max + skin`` of i when the list
was last built, padded with N. It is a *full* list -- each pair appears in both
rows -- so per-particle sums need no scatter, and the tangential history of
contact (i, j) is stored in i's slot for j (shape (N, K, dim)), as LIGGGHTS
stores it per neighbour. When the contacts are evaluated once per pair (a
:class:`PairTable` and a core model, :func:`jaxdem.forces.compact_pairs`) the
history is stored once per listed pair instead, in the table's order (shape
(P, dim)): a step then reads and writes it in place, and only a rebuild moves
it (:func:`carry_history`). The two layouts are told apart by their rank;
:func:`slot_history` gives the per-slot view of either.

Builders (``NeighbourSearch.backend``):

- ``"cells"`` (default), :class:`CellList`: particles sorted into a grid of
  cells at least ``reach`` wide (one sort of cell hashes), candidates
  from the 3^dim surrounding cells. In free space and in a deforming periodic
  cell (fractional coordinates) alike. It replaced jax-md's cell list after
  measurement: 108 ms against ~4 ms per rebuild for 8,192 spheres on 2 CPU
  cores, and jax-md 0.2.29's cell list misses pairs in fractional coordinates
  (docs/design.md, "Neighbour search").
- ``"jax-md"``: ``jax_md.partition.neighbor_list`` (dense format; all-pairs
  candidates in a periodic cell), kept as the reference the grid is tested against.
- ``brute_force=True``, :class:`AllPairs`: every row lists all other particles,
  nothing is ever rebuilt.

The list is rebuilt inside ``jit`` when a particle may have moved into range
(2 max|u - c| > skin for both c = 0 and c the centre of the displacements'
bounding box, u the displacement since the last build, :func:`needs_rebuild`;
in a periodic cell 2 max|u| plus the cell's own deformation, see
:func:`update_periodic`); after every
rebuild :func:`carry_history` carries each contact's history into its new slot or pair.
Capacity overflow is a flag (``did_buffer_overflow``): the runner
(:mod:`jaxdem.simulate`) reallocates a larger list on the host and re-runs the
chunk. Under ``vmap`` the batch can share one rebuild decision
(:func:`shared_rebuild`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._pytree import pytree_dataclass, static_field
from .cell import inverse, transform, widths as cell_widths
from .contact.geometry import dot


def _jax_md():
    """``(jax_md.partition, jax_md.space)``, imported on first use: only the ``"jax-md"`` backend needs them,
    and ``import jax_md`` loads the whole package (its energy, nn and rigid-body modules: 6-9 s on the CI
    machine, most of ``import jaxdem``), so the default cell list does not pay for it."""
    from jax_md import partition, space

    return partition, space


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


# ----------------------------------------------------------------------------------------------------------------------
# Sorted cell grid (the default builder)
# ----------------------------------------------------------------------------------------------------------------------

#: densest packing fraction of equal disks (2D) / spheres (3D): bounds a cell's expected occupancy at allocation
_DENSEST = {2: 0.9069, 3: 0.7405}

_shared_rebuild_axes: tuple[str, ...] = ()


@contextlib.contextmanager
def shared_rebuild(axis_names: tuple[str, ...]):
    """Within this context (at trace time), lists rebuild for the whole batch at once.

    Under ``vmap`` the rebuild conditional of :func:`update` (a ``lax.cond``, or
    with a near part a ``lax.switch`` of keep / order / rebuild) has a batched
    predicate and becomes a ``select``: every member of the batch then pays a
    rebuild on *every* step. Inside ``jax.vmap(..., axis_name=name)`` traced in
    this context, the predicate is reduced over the named axes (``lax.pmax``),
    so the batch rebuilds together, only when one of its members needs it, and
    the cond stays a branch. The same reduction keeps the contact model's
    conditional (:func:`jaxdem._fusion.evaluated_once`) a branch.
    :func:`jaxdem.calibrate.sweep` uses it.
    """
    global _shared_rebuild_axes
    previous, _shared_rebuild_axes = _shared_rebuild_axes, tuple(axis_names)
    try:
        yield
    finally:
        _shared_rebuild_axes = previous


def _any_in_batch(flag: Array) -> Array:
    if not _shared_rebuild_axes:
        return flag
    return jax.lax.pmax(flag.astype(jnp.int32), _shared_rebuild_axes) > 0


@pytree_dataclass
class CellList:
    """A dense (N, K) Verlet list built by sorting particles into a grid of cells.

    Build (O(N log N), inside ``jit``): each particle's cell c = floor((x - origin) / a)
    (free space, clamped to the grid) or floor(s n) mod n (fractional coordinates s of
    a periodic cell); one sort by cell hash gives each cell's members,
    stored in a (cells, C) table; the candidates of particle i are the members of
    the 3^dim cells around its own, kept where |x_j - x_i| < reach = cutoff + skin
    and compacted into row i (counted down the (M, N) columns of candidates). A cell is at least
    ``reach`` wide (in a periodic cell: its perpendicular width), so no pair within reach is missed; a clamped free-space
    grid keeps that property because clamping is monotonic.

    Attributes:
      idx: (N, K) int32 neighbour indices, padded with N.
      reference_position: positions at the last build [m] (fractional in a periodic cell).
      reference_shape: periodic cell shape h at the last build, or ``None``.
      full: a cell or a row had more members than its capacity at the last build.
      cell_full: a grid cell had more members than its capacity (then ``full`` is set too).
      too_fine: a periodic cell deformed until a grid cell is narrower than ``reach``.
      pairs: the compact half list of the listed pairs (:class:`PairTable`), or ``None``
        (``NeighbourSearch(compact=False)``).
      walls: the compact list of the particle-wall pairs within the skin (:class:`WallTable`),
        or ``None`` (no walls, or ``compact=False``).
      grid: cells per axis (static); cell_capacity: C (static).
      origin, cell_size: the free-space grid's lower corner and cell widths [m] (static; ``None`` when periodic).
      reach, skin: list range and Verlet skin [m] (static).
    """

    idx: Array
    reference_position: Array
    reference_shape: Array | None
    full: Array
    cell_full: Array
    too_fine: Array
    pairs: "PairTable | None"
    walls: "WallTable | None"
    grid: tuple = static_field()
    cell_capacity: int = static_field()
    origin: tuple | None = static_field()
    cell_size: tuple | None = static_field()
    reach: float = static_field()
    skin: float = static_field()

    @property
    def periodic(self) -> bool:
        return self.origin is None

    @property
    def did_buffer_overflow(self) -> Array:
        """A row, a cell or the pair table was full, or the grid became too fine: the runner reallocates."""
        flag = self.full | self.too_fine
        for table in (self.pairs, self.walls):
            if table is not None:
                flag = flag | table.full
        return flag


@pytree_dataclass
class PairTable:
    """The listed pairs once each, compacted, and where each slot of the full list finds its pair.

    The full (N, K) list holds every pair twice and, padded to the longest
    row, mostly empty slots (a settling 1,024-sphere pack: 4,322 of 16,384
    slots listed). The contact kernel is the costly part of a step and costs
    the same on an empty slot as on a contact, so :mod:`jaxdem.forces`
    evaluates it on this table instead -- the pairs (i, j = idx[i, k]) with
    i < j, each once -- and gathers the results back into the (N, K) layout
    (the mirror slot, j's slot for i, gets the contact seen from j). The
    table is rebuilt with the list, so a step pays only gathers.

    Attributes:
      slot: (P,) flat index i K + k of each pair's primary slot (i < idx[i, k]), padded with N K.
      source: (N, K) per slot, the row of the (2P + 1)-row table [pairs seen from i; pairs seen
        from j; zeros] that holds its contact: p, P + p for a mirror slot, 2P for padding.
      full: more pairs were listed than the table holds (the runner reallocates).
      near: with a near part (:func:`near_first`; None without): the table's first ``near`` pairs are the listed
        pairs that could touch at the last ordering, so the others cannot touch while no particle has moved
        ``NEAR_SKIN`` x skin / 2 from ``near_reference`` (the table's capacity: not ordered yet, all may).
      near_reference: (N, dim) the positions at the last ordering [m] (inf: not ordered yet).
      near_skin: () the near part's gap, ``NEAR_SKIN`` x skin at allocation [m].
      moved_to: (P,) with a near part, where each pair of the table as built is now (``source`` indexes the
        table as built: the orderings move the pairs, not the (N, K) map).
    """

    slot: Array
    source: Array
    full: Array
    near: Array | None = None
    near_reference: Array | None = None
    near_skin: Array | None = None
    moved_to: Array | None = None

    @property
    def capacity(self) -> int:
        return self.slot.shape[0]


UNROLLED_PLACES = 32
"""Grid cells of at most this many places (and list rows of at most this many slots) are counted by unrolled
adds in :func:`_search` and :func:`pair_table` (fastest on XLA:CPU); wider ones by a cumsum (and an argmax),
whose compile time does not grow with the width. Wide cells are those of small periodic
specimens, whose few grid cells (2 x 2 x 2 for 60 spheres) hold all the particles: 149 places unrolled made the
rebuild a 12 s compilation and a specimen's compaction chunk 19 s (docs/design.md, "Neighbour search")."""


def slot_pairs(idx: Array, slot: Array) -> tuple[Array, Array, Array, Array]:
    """(listed, i, j, s) of flat slots ``slot`` (P,) of the list ``idx`` (N, K): s = i K + k, j = idx[i, k];
    padding (slot = N K) is not listed and reads slot 0 (i = j = 0)."""
    n, k = idx.shape
    listed = slot < n * k
    s = jnp.where(listed, slot, 0)
    return listed, s // k, jnp.where(listed, idx.reshape(-1)[s], 0), s


def pair_table(idx: Array, capacity: int, full: Array | None = None) -> PairTable:
    """The :class:`PairTable` of a symmetric full list ``idx`` (N, K), padded with N, for ``capacity`` pairs."""
    n, k = idx.shape
    primary = (idx < n) & (idx > jnp.arange(n, dtype=jnp.int32)[:, None])  # (N, K)
    # each primary slot's rank: the primary slots of the rows before (a cumsum over N) and of its own row before it
    # (counted slot by slot: on XLA:CPU a cumsum or a reduction along a short axis is slow, 31,250 x 16: ~1.3 ms)
    if k <= UNROLLED_PLACES:
        within, count = [], jnp.zeros(n, jnp.int32)
        for slot_k in range(k):
            count = count + jnp.where(primary[:, slot_k], 1, 0)
            within.append(count)
        within = jnp.stack(within, axis=1) if k else jnp.zeros((n, 0), jnp.int32)
    else:  # wide rows: one cumsum (unrolled adds would compile K-long chains)
        within = jnp.cumsum(primary, axis=1, dtype=jnp.int32)
        count = within[:, -1]
    rank = ((jnp.cumsum(count) - count)[:, None] + within - 1).reshape(-1)
    primary = primary.reshape(-1)
    overflow = jnp.any(rank >= capacity)
    slot = jnp.full(capacity + 1, n * k, jnp.int32).at[jnp.where(primary & (rank < capacity), rank, capacity)].set(
        jnp.arange(n * k, dtype=jnp.int32))[:capacity]
    listed, i, j, _ = slot_pairs(idx, slot)
    # j's slot for i: the list is symmetric, so there is one (looked for slot by slot, as above)
    row_j = idx[j]
    if k <= UNROLLED_PLACES:
        found, at = jnp.zeros(capacity, bool), jnp.zeros(capacity, jnp.int32)
        for slot_k in range(k):
            hit = row_j[:, slot_k] == i
            found, at = found | hit, jnp.where(hit & ~found, slot_k, at)
    else:
        hit = row_j == i[:, None]
        found, at = jnp.any(hit, axis=1), jnp.argmax(hit, axis=1).astype(jnp.int32)
    mirror = jnp.where(listed & found, j * k + at, n * k)
    p = jnp.arange(capacity, dtype=jnp.int32)
    source = jnp.full(n * k + 1, 2 * capacity, jnp.int32).at[jnp.where(listed, slot, n * k)].set(p).at[mirror].set(capacity + p)
    return PairTable(slot, source[:n * k].reshape(n, k), overflow if full is None else full | overflow)


#: the near part of a blocked pair table, as a fraction of the skin (None: no near part). A pair table evaluated in
#: blocks (jaxdem.forces.PAIR_BLOCKS_FROM, on a CPU) lists every pair within the skin, and settled more than a
#: third of them do not touch (the 31k settle at step 12,000: 68k of 111k); ordered with the pairs whose gap is below
#: NEAR_SKIN x skin first, the blocks past them are skipped until some particle has moved NEAR_SKIN x skin / 2.
#: In-process A/B on the 31k settle's states (the runner's chunk, fastest of 6, float64): steps 2,000 / 12,000 /
#: 20,000: 4.91 / 10.01 / 8.39 ms per step without, 4.26 / 8.93 / 7.84 at 0.25, 4.14 / 8.28 / 7.18 at 0.125
#: (docs/design.md, "The near part of a blocked pair table")
NEAR_SKIN = 0.125


def _inclusive_count(flags: Array) -> Array:
    """The running count of ``flags`` (B,) bool as int32 (the cumsum), in rows of 512: a cumsum along each row,
    then one of the rows' totals.

    On XLA:CPU, 131,072 flags (the 31k settle's table): a flat ``jnp.cumsum`` 1.32 ms, rows of 512 0.84 ms
    (compiled in 0.3 s); 32 unrolled adds per row were 0.44 ms but took 1.6 s to compile, which the 31k
    settle's program paid twice (measured 2026-12-24).
    """
    width = 512
    if flags.shape[0] <= width or flags.shape[0] % width:
        return jnp.cumsum(flags, dtype=jnp.int32)
    within = jnp.cumsum(flags.reshape(-1, width).astype(jnp.int32), axis=1)
    total = within[:, -1]
    return (within + (jnp.cumsum(total) - total)[:, None]).reshape(-1)


def with_near_part(table: PairTable, position: Array, near_skin) -> PairTable:
    """``table`` with a near part of gap ``near_skin`` that is not ordered yet (every pair may touch; :func:`near_first`
    orders it)."""
    dtype = jnp.asarray(position).dtype
    return table.replace(near=jnp.asarray(table.capacity, jnp.int32), near_reference=jnp.full(jnp.shape(position), jnp.inf, dtype),
                         near_skin=jnp.asarray(near_skin, dtype), moved_to=jnp.arange(table.capacity, dtype=jnp.int32))


def near_first(table: PairTable, idx: Array, position: Array, radius: Array, history: Array) -> tuple[PairTable, Array]:
    """Order a pair table with a near part at ``position``: its listed pairs whose gap is below its ``near_skin``
    first, then its other listed pairs, each in the table's order, then its padding; ``history`` (P, H)
    moves with its pairs (the others' is zero: they do not touch).

    A pair whose gap was g at the ordering has since closed it by at most |u_i - u_j| <= 2 max |u| (u the
    displacements since), so the pairs past the near ones cannot touch while :func:`near_stale` is false and
    the contact kernel may skip them (:func:`jaxdem.forces.interactions`). The same contacts, forces and
    history as the unordered table: only the order of the pairs and of their zero contributions changes.
    """
    p = table.capacity
    listed, i, j, _ = slot_pairs(idx, table.slot)  # listed: a prefix of the table, it is compacted
    d = position[j] - position[i]
    reach = radius[i] + radius[j] + table.near_skin
    near = listed & (dot(d, d) < reach * reach)
    count = _inclusive_count(near)
    m = count[-1]
    q = jnp.arange(p, dtype=jnp.int32)
    to = jnp.where(near, count - 1, jnp.where(listed, m + q - count, q))  # near pairs, then the far ones, then padding
    from_ = jnp.zeros_like(q).at[to].set(q, unique_indices=True)
    history = jnp.where(near.reshape((-1,) + (1,) * (history.ndim - 1)), history, 0)[from_]
    table = table.replace(slot=table.slot[from_], near=m, near_reference=jnp.asarray(position), moved_to=to[table.moved_to])
    return table, history


def without_near_part(nb):
    """``nb`` with its pair table's near part removed (a list without one unchanged): for a contact model that
    :mod:`jaxdem.forces` evaluates per slot, which reads neither the table's order nor its per-pair history."""
    table = getattr(nb, "pairs", None)
    if table is None or table.near is None:
        return nb
    return nb.replace(pairs=table.replace(near=None, near_reference=None, near_skin=None, moved_to=None))


def near_part_like(new, old):
    """``new`` (a reallocated list) with a near part exactly when ``old`` had one, so that a run's pytree keeps its
    structure (a results file's checkpoint and a resumed run's template are made from the first one). A table
    that outgrows ``forces.PAIR_BLOCKS_FROM`` is then evaluated in blocks without skipping; one that shrinks below
    it keeps a near part that the whole-table evaluation ignores."""
    table, before = getattr(new, "pairs", None), getattr(old, "pairs", None)
    if table is None or before is None or (table.near is None) == (before.near is None):
        return new
    if table.near is not None:
        return without_near_part(new)
    return new.replace(pairs=with_near_part(table, before.near_reference, before.near_skin))  # not ordered yet


def forget_near(nb):
    """``nb`` with its near part (if any) marked not ordered: every block evaluated until it is ordered again.
    For a caller that changes the particles' radii, which the ordering's gaps were measured with
    (:func:`near_stale` watches displacements only; :func:`radii_changed`)."""
    table = getattr(nb, "pairs", None)
    if table is None or table.near is None:
        return nb
    return nb.replace(pairs=table.replace(near=jnp.asarray(table.capacity, jnp.int32),
                                          near_reference=jnp.full_like(table.near_reference, jnp.inf)))


def radii_changed(nb):
    """``nb`` after the particles' radii have changed (``jaxdem.specimen.compact``'s expansion stages): the wall
    table's gaps and the near part's were measured with the old radii, and the rebuild test watches displacements
    only, so a non-periodic :class:`CellList` is marked for a rebuild at the next step (its reference positions
    set to inf: :func:`needs_rebuild` holds; the rebuild orders the near part) and any other list's near part is
    marked not ordered (:func:`forget_near`). The pair search's cutoff (``reach``, fixed at allocation) does not
    depend on the radii: a list allocated for the largest radii stays valid."""
    if isinstance(nb, CellList) and not nb.periodic:
        nb = nb.replace(reference_position=jnp.full_like(nb.reference_position, jnp.inf))
    return forget_near(nb)


def near_stale(nb, position: Array) -> Array:
    """Whether a list's pair table has a near part that :func:`near_first` must order again at ``position``: some
    particle has moved the table's ``near_skin`` / 2 since the last ordering (one predicate for the batch inside
    :func:`shared_rebuild`). False without a near part."""
    table = getattr(nb, "pairs", None)
    if table is None or table.near is None:
        return jnp.array(False)
    return _any_in_batch(_moved_beyond(position - table.near_reference, 0.5 * table.near_skin))


def order_near(nb, position: Array, radius: Array, history: Array):
    """:func:`near_first` on a list's pair table (``nb`` and ``history`` unchanged without a near part)."""
    table = getattr(nb, "pairs", None)
    if table is None or table.near is None or radius is None:
        return nb, history
    table, history = near_first(table, nb.idx, position, radius, history)
    return nb.replace(pairs=table), history


def _near_part_wanted(nb, capacity: int) -> bool:
    """Whether a new pair table of ``capacity`` pairs gets a near part: NEAR_SKIN set, a non-periodic list, and
    a table that :mod:`jaxdem.forces` evaluates in blocks (read at allocation: the table's layout is fixed then)."""
    from . import forces

    return (NEAR_SKIN is not None and not nb.periodic and capacity >= forces.PAIR_BLOCKS_FROM and capacity > forces.PAIR_BLOCK
            and jax.default_backend() in forces.BLOCKED_BACKENDS)


@pytree_dataclass
class WallTable:
    """The particle-wall pairs that can touch before the next rebuild, compacted.

    A scene with W walls has N W particle-wall pairs, most of them far apart
    (a settling 8,192-sphere box: 41k pairs, a few thousand near a wall). At a
    build the table lists the pairs whose gap s - R (s the distance of the
    centre from the plane) is below the skin; the list is rebuilt when
    max |u| + max |d_wall| (the particles' and the walls' displacements since)
    passes the skin, so no listed-out pair can have closed its gap. The wall
    contacts are evaluated on the table and gathered back into the (N, W) layout
    where a consumer reads them; their history stays per table entry, (Q, H)
    (:func:`carry_wall_history` moves it when the table is rebuilt).

    Attributes:
      particle, wall: (Q,) the pairs' particle and wall (padding: N and 0).
      source: (N, W) per particle-wall pair, its row in the table (Q: not listed, zero).
      reference_point: (W, dim) the walls' points at the build [m].
      full: more pairs were near a wall than the table holds (the runner reallocates).
    """

    particle: Array
    wall: Array
    source: Array
    reference_point: Array
    full: Array

    @property
    def capacity(self) -> int:
        return self.particle.shape[0]


def _wall_gaps(position: Array, radius: Array, walls) -> Array:
    """(N, W) gap s - R between each sphere and each plane (negative: overlap)."""
    return dot(position[:, None] - walls.point[None], walls.normal[None]) - radius[:, None]


def wall_table(position: Array, radius: Array, walls, skin: float, capacity: int, full: Array | None = None) -> WallTable:
    """The :class:`WallTable` of the particle-wall pairs with a gap below ``skin``, for ``capacity`` pairs."""
    n, w = position.shape[0], walls.point.shape[0]
    near = (_wall_gaps(position, radius, walls) < skin).reshape(-1)
    rank = jnp.cumsum(near) - 1
    overflow = jnp.any(rank >= capacity)
    flat = jnp.full(capacity + 1, n * w, jnp.int32).at[jnp.where(near & (rank < capacity), rank, capacity)].set(
        jnp.arange(n * w, dtype=jnp.int32))[:capacity]
    listed = flat < n * w
    q = jnp.arange(capacity, dtype=jnp.int32)
    source = jnp.full(n * w + 1, capacity, jnp.int32).at[jnp.where(listed, flat, n * w)].set(q)[:n * w].reshape(n, w)
    return WallTable(jnp.where(listed, flat // w, n), jnp.where(listed, flat % w, 0), source, walls.point,
                     overflow if full is None else full | overflow)


def walls_of(nbrs) -> WallTable | None:
    """The list's :class:`WallTable`, or ``None``."""
    return getattr(nbrs, "walls", None)


def pairs_of(nbrs) -> PairTable | None:
    """The list's :class:`PairTable`, or ``None`` (jax-md lists, all pairs, ``compact=False``)."""
    return getattr(nbrs, "pairs", None)


def capacity_overflow(nbrs) -> bool:
    """Host-side: did the list overflow a *capacity* (more slots or pairs needed), rather than its grid becoming too fine?"""
    return slots_overflow(nbrs) or pairs_overflow(nbrs)


def slots_overflow(nbrs) -> bool:
    """Host-side: was a row or a grid cell full at a build (more slots needed)?"""
    if isinstance(nbrs, CellList):
        return bool(nbrs.full)
    return bool(getattr(nbrs, "inner", nbrs).did_buffer_overflow)


def pairs_overflow(nbrs) -> bool:
    """Host-side: did the list's :class:`PairTable` or :class:`WallTable` overflow (more pairs than its capacity)?"""
    return isinstance(nbrs, CellList) and (_full(nbrs.pairs) or _full(nbrs.walls))


def _full(table) -> bool:
    return table is not None and bool(table.full)


def grown_capacity(nbrs, extra_slots: int, extra_pairs: int, extra_walls: int, extra_cells: int = 0) -> tuple[int, int, int, int]:
    """Host-side: the extra row slots (+25 %), pairs and wall pairs (+100 %: tables fill faster than rows as a
    packing compacts) and grid-cell places (+25 %, at least one) to reallocate with after ``nbrs`` overflowed.

    A full cell needs more places per cell: the allocation sizes cells for the state the chunk started from,
    so without them the re-run chunk would fill the same cell again (and the runner reallocate forever).
    """
    if isinstance(nbrs, CellList) and bool(nbrs.cell_full):
        extra_cells += max(1, nbrs.cell_capacity // 4)
    if slots_overflow(nbrs):
        extra_slots += max(4, nbrs.idx.shape[1] // 4)
    if _full(pairs_of(nbrs)):
        extra_pairs = max(extra_pairs, 64, nbrs.pairs.capacity)
    if _full(walls_of(nbrs)):
        extra_walls = max(extra_walls, 64, nbrs.walls.capacity)
    return extra_slots, extra_pairs, extra_walls, extra_cells


def _offsets(grid: tuple, periodic: bool) -> np.ndarray:
    """The 3^dim neighbour-cell offsets; in a periodic grid of fewer than 3 cells per axis, without repeats."""
    axes = []
    for g in grid:
        o = np.array([-1, 0, 1])
        if periodic and g < 3:
            o = np.arange(g)  # every cell of that axis once (offsets taken mod g)
        axes.append(o)
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def _cell_coordinates(nb: CellList, x: Array) -> Array:
    """Integer cell coordinates (N, dim), int32 (an int64 grid, the default with x64 on, made the search int64)."""
    grid = jnp.asarray(nb.grid, jnp.int32)
    if nb.periodic:
        return jnp.floor(x * grid).astype(jnp.int32) % grid
    c = jnp.floor((x - jnp.asarray(nb.origin, x.dtype)) / jnp.asarray(nb.cell_size, x.dtype)).astype(jnp.int32)
    return jnp.clip(c, 0, grid - 1)


def _sorted_by_cell(hashes: Array, cells: int) -> tuple[Array, Array]:
    """(order, sorted_hash): the particles sorted by cell hash, ties in index order (a stable argsort).

    One sort of the keys hash N + i, where they fit the integer type: XLA:CPU sorts a single array of
    integers ~6x faster than the (key, index) pair of ``argsort`` (8,192 particles: 0.28 against 1.8 ms).
    """
    n = hashes.shape[0]
    wide = jnp.int64 if jax.config.jax_enable_x64 else jnp.int32
    if cells * n >= np.iinfo(wide).max:
        order = jnp.argsort(hashes).astype(jnp.int32)
        return order, hashes[order]
    key = jax.lax.sort(hashes.astype(wide) * n + jnp.arange(n, dtype=wide))
    return (key % n).astype(jnp.int32), (key // n).astype(jnp.int32)


def _sorted_grid(nb: CellList, x: Array) -> tuple[Array, Array, Array, Array]:
    """The particles in the grid: their cell coordinates (N, dim), the flat hash of a cell, the (cells + 1, C)
    table of each cell's particles (padded with N; the extra row: "no cell"), and the cell-overflow flag."""
    n = x.shape[0]
    grid = np.asarray(nb.grid)
    cells = int(np.prod(grid))
    strides = [int(v) for v in np.concatenate([[1], np.cumprod(grid)[:-1]])]

    def flat(c):  # multiply-adds: an integer dot product is a slow loop on XLA:CPU
        return sum(c[..., d] * strides[d] for d in range(len(strides)))

    c = _cell_coordinates(nb, x)
    hashes = flat(c)
    order, sorted_hash = _sorted_by_cell(hashes, cells)
    counts = jnp.bincount(hashes, length=cells)
    start = jnp.cumsum(counts) - counts  # first sorted slot of each cell
    rank = jnp.arange(n) - start[sorted_hash]
    cell_full = jnp.any(rank >= nb.cell_capacity)
    table = jnp.full((cells + 1, nb.cell_capacity), n, jnp.int32)
    table = table.at[sorted_hash, rank].set(order, mode="drop")
    return c, flat, table, cell_full


def _search(nb: CellList, x: Array, shape: Array | None, k: int | None) -> tuple[Array, Array | None, Array]:
    """The particles within reach of each particle: (count (N,), rows (N, k) padded with N or None, cell_full).

    A loop over the 3^dim neighbour cells: each pass gathers the C places of one neighbour cell of every
    particle, (N, C), tests their distance and scatters the ones in range into the rows after those found
    so far. Every array of a pass is O(N C) and stays in cache; the (3^dim C, N) candidates of all cells at
    once did not (31,250 spheres: 4.2 million candidates, rebuilt in ~46 ms, most of it writing and reading
    arrays of 17-34 MB; docs/design.md, "Neighbour search"). Rows hold their neighbours in the order of the
    cells' offsets, then of the cells' places (their sorted index order). ``k = None``: count only.
    """
    n = x.shape[0]
    grid = np.asarray(nb.grid)
    cells = int(np.prod(grid))
    c, flat, table, cell_full = _sorted_grid(nb, x)
    grid_i = jnp.asarray(grid, jnp.int32)
    own = jnp.arange(n, dtype=jnp.int32)
    xs = jnp.concatenate([x, x[:1]])
    width = 1 if k is None else k + 1  # a row's k slots and one that takes what does not fit

    def one_cell(carry, offset):
        count, rows = carry
        nc = c + offset
        if nb.periodic:
            nh = flat(nc % grid_i)
        else:
            nh = jnp.where(jnp.all((nc >= 0) & (nc < grid_i), axis=-1), flat(nc), cells)
        cand = table[nh]  # (N, C)
        d = xs[cand] - x[:, None, :]
        if shape is not None:
            d = transform(shape, d - jnp.round(d))
        in_range = (cand < n) & (cand != own[:, None]) & (dot(d, d) < nb.reach**2)
        if cand.shape[1] <= UNROLLED_PLACES:
            at = []  # each one's slot in its row, counted place by place (a cumsum along a short axis is slow on XLA:CPU)
            for place in range(cand.shape[1]):
                count = count + jnp.where(in_range[:, place], 1, 0)
                if k is not None:
                    at.append(count - 1)
            if k is not None:
                at = jnp.stack(at, axis=1)
        else:  # wide cells: the same counts by one cumsum (the unrolled adds would compile C-long chains)
            at = count[:, None] + jnp.cumsum(in_range, axis=1, dtype=jnp.int32) - 1
            count = at[:, -1] + 1
        if k is not None:
            slot = jnp.where(in_range & (at < k), at, k)
            rows = rows.at[(own * width)[:, None] + slot].set(cand)
        return (count, rows), None

    offsets = jnp.asarray(_offsets(nb.grid, nb.periodic), jnp.int32)
    rows = jnp.full(n * width, n, jnp.int32)
    (count, rows), _ = jax.lax.scan(one_cell, (jnp.zeros(n, jnp.int32), rows), offsets)
    return count, None if k is None else rows.reshape(n, width)[:, :k], cell_full


def _build(nb: CellList, x: Array, shape: Array | None) -> CellList:
    """Rebuild ``nb`` at positions ``x`` (fractional with a periodic ``shape``)."""
    n, k = nb.idx.shape
    count, idx, cell_full = _search(nb, x, shape, k)
    row_full = jnp.any(count > k)
    too_fine = jnp.array(False)
    if shape is not None:  # every grid cell must stay at least `reach` wide (axes of < 3 cells search all of theirs)
        widths = cell_widths(shape)
        grid = np.asarray(nb.grid)
        too_fine = jnp.any((widths / jnp.asarray(grid, widths.dtype) < nb.reach) & jnp.asarray(grid >= 3))
    # the flags stay set until the runner reallocates (a later build that fits does not clear them)
    pairs = None if nb.pairs is None else pair_table(idx, nb.pairs.capacity, nb.pairs.full)
    if pairs is not None and nb.pairs.near is not None:
        pairs = with_near_part(pairs, nb.pairs.near_reference, nb.pairs.near_skin)
    return nb.replace(idx=idx, reference_position=x, reference_shape=shape, full=nb.full | cell_full | row_full, cell_full=nb.cell_full | cell_full,
                      too_fine=nb.too_fine | too_fine,
                      pairs=pairs)


def _grid_for(extent: np.ndarray, reach: float, n: int) -> np.ndarray:
    """Cells per axis: as many as fit at width >= reach, coarsened so that there are at most max(8 N, 64) cells."""
    grid = np.maximum(np.floor(extent / reach), 1).astype(int)
    while np.prod(grid) > max(8 * n, 64):
        grid = np.maximum(grid // 2, 1)
    return grid


def _in_whole_blocks(capacity: int) -> int:
    """A pair-table capacity, rounded up to whole blocks where :mod:`jaxdem.forces` evaluates the table in blocks
    (``PAIR_BLOCK`` pairs each, from ``PAIR_BLOCKS_FROM``): a table that is not would be padded to whole blocks,
    and its outputs cut back, every step (31k settle: 117,187 -> 131,072 pairs, the length the blocks had anyway)."""
    from . import forces  # forces imports this module

    if capacity < forces.PAIR_BLOCKS_FROM:
        return capacity
    return -(-capacity // forces.PAIR_BLOCK) * forces.PAIR_BLOCK


def _table_size(wanted: float, largest: int, scale: int | None = None) -> int:
    """A table capacity: ``wanted`` rounded up to the next eighth of ``scale`` (default ``largest``, the most it
    can ever need), at most ``largest``.

    Coarse sizes make reallocations land on shapes that are already compiled
    (a compaction that grows its tables several times compiles a few chunks, not one per reallocation).
    """
    step = max(int(np.ceil((largest if scale is None else scale) / 8)), 1)
    return max(min(int(np.ceil(wanted / step)) * step, largest), 1)


# allocation runs on the host between chunks: jitted, so that it compiles a few programs per shape, not one per operation
@jax.jit
def _longest_row(nb: CellList, x: Array, shape: Array | None) -> Array:
    return jnp.max(_search(nb, x, shape, None)[0])


@jax.jit
def _pair_count(idx: Array) -> Array:
    n = idx.shape[0]
    return jnp.sum((idx < n) & (idx > jnp.arange(n)[:, None]))


@functools.partial(jax.jit, static_argnums=3)
def _near_wall_count(position: Array, radius: Array, walls, skin: float) -> Array:
    return jnp.sum(_wall_gaps(position, radius, walls) < skin)


_build_jit = jax.jit(_build)
_pair_table_jit = jax.jit(pair_table, static_argnums=1)
_wall_table_jit = jax.jit(wall_table, static_argnums=(3, 4))


def _allocate_cells(search: "NeighbourSearch", position, extra_capacity: int, cell, extra_pairs: int = 0, walls=None, radius=None,
                    extra_walls: int = 0, extra_cells: int = 0) -> CellList:
    reach = search.cutoff + search.skin
    n, dim = position.shape
    if cell is not None:
        x = cell.fractional(position)
        shape = jnp.asarray(cell.shape)
        widths = np.asarray(cell.widths())
        # margin: the cell may shrink by 1/(1 + margin) before the grid is too fine (then it is reallocated)
        grid = _grid_for(widths / (1.0 + search.grid_margin), reach, n)
        origin = cell_size = None
        cell_volume = float(np.prod(widths / grid))
    else:
        x, shape = jnp.asarray(position), None
        pos = np.asarray(position)
        # the grid's lower corner: the box's (the origin for a box given as an extent), or the particles' if lower
        lower = pos.min(0) if search.box is None else np.minimum(pos.min(0), 0.0 if search.box_lower is None else np.asarray(search.box_lower))
        extent = np.asarray(search.box) if search.box is not None else pos.max(0) - lower
        extent = np.maximum(extent, reach)
        grid = _grid_for(extent, reach, n)
        origin, size = tuple(float(v) for v in lower), extent / grid
        cell_size = tuple(float(v) for v in size)
        cell_volume = float(np.prod(size))
    nb = CellList(jnp.zeros((n, 0), jnp.int32), x, shape, jnp.array(False), jnp.array(False), jnp.array(False), None, None, tuple(int(g) for g in grid),
                  1, origin, cell_size, reach, search.skin)
    # cell capacity: the larger of today's occupancy and twice a cell at the densest packing of the mean particle,
    # plus what a reallocation after a full cell asks for (today's occupancy alone would give the same capacity back)
    occupancy = np.bincount(np.ravel_multi_index(np.asarray(_cell_coordinates(nb, x)).T, grid)).max()
    r_mean = search.mean_radius
    particle = np.pi * r_mean**2 if dim == 2 else 4.0 / 3.0 * np.pi * r_mean**3
    dense = 2.0 * _DENSEST[dim] * cell_volume / particle
    nb = nb.replace(cell_capacity=max(int(np.ceil(search.capacity_multiplier * max(occupancy, dense))), search.min_cell) + int(extra_cells))
    k = max(int(np.ceil(search.capacity_multiplier * int(_longest_row(nb, x, shape)))), search.min_row) + int(extra_capacity)
    nb = _build_jit(nb.replace(idx=jnp.zeros((n, max(k, 1)), jnp.int32)), x, shape)
    if not search.compact:
        return nb
    # pair capacity: today's pairs with the same head-room, at least half of the slots' pairs (a packing that
    # compacts fills its rows; a table sized for a loose state alone overflows and recompiles the run), at
    # most all of them (then it cannot overflow)
    slot_pairs = n * nb.idx.shape[1] // 2
    listed = int(_pair_count(nb.idx))
    if search.pair_capacity and listed + int(extra_pairs) <= search.pair_capacity:
        capacity = min(search.pair_capacity, slot_pairs)  # the scene's own size, while it holds today's pairs
    else:
        wanted = max(search.capacity_multiplier * listed + int(extra_pairs), slot_pairs / 2, search.min_pairs)
        capacity = _table_size(wanted, slot_pairs)
    table = _pair_table_jit(nb.idx, _in_whole_blocks(capacity))
    nb = nb.replace(pairs=with_near_part(table, x, NEAR_SKIN * search.skin) if _near_part_wanted(nb, table.capacity) else table)
    if walls is None or radius is None:
        return nb
    position = jnp.asarray(position)
    near = int(_near_wall_count(position, radius, walls, search.skin))
    if search.wall_capacity and near + int(extra_walls) <= search.wall_capacity:
        capacity = min(search.wall_capacity, n * walls.count)  # the scene's own size, while it holds today's pairs
    else:
        # at least one pair per particle (walls that close in on a packing bring particles near; a small packing
        # in a box has most of its particles by a wall), in steps of N / 8, at most every particle-wall pair
        capacity = _table_size(max(search.capacity_multiplier * near + int(extra_walls), n), n * walls.count, scale=n)
    return nb.replace(walls=_wall_table_jit(position, radius, walls, search.skin, capacity))


def _update_cells(nb: CellList, position: Array, history: Array, cell, walls=None, radius=None) -> tuple[CellList, Array]:
    """Rebuild when some particle may have come within reach of one not listed (and remap the history).

    With a :class:`WallTable` (and the ``walls`` and ``radius`` it was built for) also when an unlisted
    particle-wall gap may have closed (:func:`needs_rebuild`; in a periodic cell when a wall has moved
    skin / 2); the table is then rebuilt too.
    """
    if nb.periodic:
        x = cell.fractional(position)
        du = x - nb.reference_position
        du = transform(cell.shape, du - jnp.round(du))
        strain = cell.shape @ inverse(nb.reference_shape) - jnp.eye(cell.dim, dtype=x.dtype)
        moved = _moved_beyond(du, 0.5 * (nb.skin - jnp.sqrt(jnp.sum(strain * strain)) * nb.reach))
        shape = cell.shape
        stale = _any_in_batch(moved | _walls_moved(nb, walls, radius))
    else:
        x, shape = position, None
        stale = _any_in_batch(needs_rebuild(nb, position, walls, radius))
    rebuilt = lambda args: _rebuilt(args[0], x, shape, position, args[1], walls, radius)  # orders a near part too
    kept = lambda args: args
    if nb.pairs is None or nb.pairs.near is None or radius is None:
        return jax.lax.cond(stale, rebuilt, kept, (nb, history))
    # one conditional of three branches (keep, order the near part, rebuild), so that a step copies the list once
    ordered = lambda args: order_near(args[0], position, radius, args[1])
    branch = jnp.where(stale, 2, jnp.where(near_stale(nb, position), 1, 0))
    return jax.lax.switch(branch, (kept, ordered, rebuilt), (nb, history))


def _walls_moved(nb: CellList, walls, radius) -> Array:
    """Whether, with a :class:`WallTable` (and the ``walls`` and ``radius`` it was built for), a wall has moved skin / 2
    (the periodic cell's test, which bounds particles and walls by skin / 2 each)."""
    if nb.walls is None or walls is None or radius is None:
        return jnp.array(False)
    return _moved_beyond(walls.point - nb.walls.reference_point, 0.5 * nb.skin)


def _pairs_stale(displacement: Array, skin: float) -> Array:
    """Whether a pair listed out at the build may have come within the cutoff.

    Such a pair was at least ``reach`` = cutoff + skin apart, and for any common
    translation c its distance has since shrunk by at most
    |u_i - u_j| <= |u_i - c| + |u_j - c|. The list therefore holds while some c
    keeps every |u_i - c| <= skin / 2. Tried first with c = 0 (the classic Verlet
    test, one boolean reduction); only when that fails with c = the centre of the
    displacements' bounding box (per component, the mid-range), which halves the
    test's value where one part of a packing stands still while another moves
    (the settle scene collapsing onto its floor: 341 -> 234 rebuilds in its 20,000
    steps at 8,192 spheres) and makes it zero for a packing that moves as a
    whole (docs/design.md, "The rebuild test").
    """
    limit = 0.5 * skin
    centred = lambda u: _moved_beyond(u - 0.5 * (jnp.max(u, axis=0) + jnp.min(u, axis=0)), limit)
    moved = _moved_beyond(displacement, limit)
    # inside shared_rebuild one predicate for the batch, so that the branch stays a branch (not a select of both)
    return moved & jax.lax.cond(_any_in_batch(moved), centred, lambda u: jnp.array(False), displacement)


def _wall_table_stale(nb: CellList, displacement: Array, walls, radius) -> Array:
    """Whether, with a :class:`WallTable`, a particle-wall pair listed out at the build may have closed its gap.

    Listed out, its gap was at least the skin; since then it has shrunk by at
    most |u_i| + |d_w| (d_w the wall's displacement), so the table holds while
    max |u_i| + max |d_w| <= skin.
    """
    if nb.walls is None or walls is None or radius is None:
        return jnp.array(False)
    d = walls.point - nb.walls.reference_point
    wall_moved = jnp.sqrt(jnp.max(dot(d, d)))
    return _moved_beyond(displacement, nb.skin - wall_moved)


def _rebuilt(nb: CellList, x: Array, shape, position: Array, history: Array, walls, radius) -> tuple[CellList, Array]:
    """A new list at ``x`` (fractional in a periodic ``shape``), its wall table at ``position``, the history carried over."""
    new = _build(nb, x, shape)
    table = nb.walls if walls is not None and radius is not None else None
    if table is not None:
        new = new.replace(walls=wall_table(position, radius, walls, nb.skin, table.capacity, table.full))
    return order_near(new, position, radius, carry_history(nb, new, history))


def split_update(nbrs) -> bool:
    """Whether :func:`needs_rebuild` and :func:`rebuild` can replace :func:`update` for this list (a non-periodic
    :class:`CellList`), so that a runner can take the rebuild decision outside the step (``simulate._chunk``)."""
    return isinstance(nbrs, CellList) and not nbrs.periodic


def needs_rebuild(nb: CellList, position: Array, walls=None, radius=None) -> Array:
    """The decision of :func:`update` for a non-periodic :class:`CellList`: an unlisted pair may have come within
    the cutoff (:func:`_pairs_stale`) or, with a :class:`WallTable`, an unlisted particle-wall pair may
    have closed its gap (:func:`_wall_table_stale`)."""
    u = position - nb.reference_position
    return _wall_table_stale(nb, u, walls, radius) | _pairs_stale(u, nb.skin)


def rebuild(nb: CellList, position: Array, history: Array, walls=None, radius=None) -> tuple[CellList, Array]:
    """What :func:`update` does when :func:`needs_rebuild`: a new list (and wall table) at ``position``, the
    history carried over."""
    return _rebuilt(nb, position, None, position, history, walls, radius)


def _moved_beyond(displacement: Array, limit) -> Array:
    """Whether some row of ``displacement`` (M, dim) is longer than ``limit`` (always, for a negative limit).

    The same test as ``2 max |u| > skin`` without the maximum: on XLA:CPU a float
    max-reduction is handed to YNNPACK, which took ~0.3 ms per step on 8,192
    particles against ~0.01 ms for this boolean reduction (docs/performance.md).
    """
    return jnp.any(dot(displacement, displacement) > limit * limit) | (limit < 0)


NeighbourList = Any  # CellList, jax_md.partition.NeighborList, PeriodicList or AllPairs


BACKENDS = ("cells", "jax-md")


def dense_neighbour_counts(position, radius, reach: float, dense_fraction: float, cell=None) -> tuple[int, int]:
    """Host-side: (the longest row, the number of pairs) within ``reach`` once the packing is compressed to
    ``dense_fraction``.

    The positions are scaled affinely, about the origin of a periodic ``cell`` (an orthogonal one: the
    scaled cell is the search's period) or about their centroid, the volume then being their bounding
    box, until the solid fraction is ``dense_fraction`` (never expanded), and the neighbours counted with
    ``scipy.spatial.cKDTree``. A random gas compressed so overlaps, but its counts match a real
    consolidation's: a 150-sphere gas at 0.25 compressed to 0.64 gives a longest row of 14 and 765
    pairs, the specimen consolidated to 100 kPa (E = 1 GPa) 15 and 867 (measured, 2026-12-21).
    """
    from scipy.spatial import cKDTree

    from .specimen.generate import solid_volume

    x, r = np.asarray(position, dtype=float), np.asarray(radius, dtype=float)
    n, dim = x.shape
    if n < 2:
        return 0, 0
    solid = solid_volume(r, dim)
    if cell is not None:
        h = np.asarray(cell.shape, dtype=float)
        if not np.allclose(h, np.diag(np.diag(h))):
            return 0, 0  # a sheared cell: no estimate (the rows then grow by reallocation)
        widths = np.diag(h)
        scale = min(1.0, (solid / np.prod(widths) / dense_fraction) ** (1.0 / dim))
        y = np.mod(x, widths) * scale
        tree = cKDTree(y, boxsize=widths * scale * (1 + 1e-12))
    else:
        extent = np.ptp(x, axis=0) + 2 * r.max()
        scale = min(1.0, (solid / np.prod(extent) / dense_fraction) ** (1.0 / dim))
        y = x.mean(0) + (x - x.mean(0)) * scale
        tree = cKDTree(y)
    counts = tree.query_ball_point(y, reach, return_length=True) - 1
    return int(counts.max()), int(counts.sum()) // 2


@dataclasses.dataclass(frozen=True)
class NeighbourSearch:
    """Host-side builder of neighbour lists for one scene.

    Attributes:
      cutoff: interaction range used for the list, 2 R_max [m].
      skin: Verlet skin [m]; the list holds pairs within cutoff + skin and is
        rebuilt when some particle may have moved skin / 2 closer to another
        (:func:`needs_rebuild`).
      capacity_multiplier: head-room on the row length K (and the grid's cell
        capacity) at allocation.
      brute_force: use :class:`AllPairs` instead of a cell list.
      box: extent of the region for the cell grid (free space: particles
        outside it are still found, in the boundary cells), from ``box_lower``.
      box_lower: the region's lower corner (``for_particles``: the particles'
        bounding box less R_max + skin/2 without a box, ``lower`` of
        ``box=(lower, upper)``); ``None``: the origin (a ``box`` given as an extent).
      periodic: the list is built in the fractional coordinates of a periodic
        :class:`~jaxdem.cell.Cell` (minimum image; ``allocate`` needs the cell).
      backend: ``"cells"`` (:class:`CellList`) or ``"jax-md"`` (the reference).
      mean_radius: mean particle radius [m], sizes the grid's cell capacity.
      grid_margin: a periodic cell may shrink by a factor 1 / (1 + margin)
        before its grid is too fine and the list is reallocated.
      compact: keep a :class:`PairTable` with the cell list, so that the contact
        kernel runs on each listed pair once instead of on every slot.
      min_row, min_pairs: rows get at least ``min_row`` slots and the pair table at least ``min_pairs``
        entries at allocation (``for_particles(dense_fraction=...)``: a specimen made to be compacted
        sizes them for its dense state; cell lists only).
      min_cell: the grid's cells get at least this many places at allocation (``for_particles(cell_capacity=)``).
      pair_capacity, wall_capacity: the sizes of the pair and the wall table the scene asks for (0: the
        heuristic sizes). An allocation uses them exactly, below the heuristic floors (half the slots' pairs,
        one wall pair per particle), whenever they hold today's pairs; a table that overflows them is
        reallocated by the usual rule. A contact model runs on every entry of its table, so a table sized
        for the scene's densest state instead of the floors is faster (the 8,192-sphere settled pack:
        3.5 N pairs and 0.3 N wall pairs instead of 4 N and N, 1.98 -> 1.56 ms per step; docs/design.md).
    """

    cutoff: float
    skin: float
    capacity_multiplier: float = 1.25
    brute_force: bool = False
    box: Any = None
    box_lower: Any = None
    periodic: bool = False
    backend: str = "cells"
    mean_radius: float = 0.0
    grid_margin: float = 0.1
    compact: bool = True
    min_row: int = 0
    min_pairs: int = 0
    pair_capacity: int = 0
    wall_capacity: int = 0
    min_cell: int = 0
    _fns: Any = dataclasses.field(default=None, compare=False, repr=False)

    @classmethod
    def for_particles(cls, position, radius, skin: float | None = None, capacity_multiplier: float = 1.25, brute_force: bool = False,
                      box=None, cell=None, backend: str = "cells", compact: bool = True, dense_fraction: float | None = None,
                      row_capacity: int | None = None, pair_capacity: int | None = None, wall_capacity: int | None = None,
                      cell_capacity: int | None = None):
        """A search sized for these radii; default skin 0.2 R_max (as in the settle benchmark).

        With a periodic ``cell`` the list is built in fractional coordinates
        (``box`` is then ignored). ``box``: the region the particles will occupy, an extent from the origin
        (dim,) or ``(lower, upper)``; default their bounding box (:attr:`box`). ``dense_fraction``: the packing will be compacted to about this solid
        fraction (a lab specimen's consolidation), so its rows are sized for that state from the start
        (:func:`dense_neighbour_counts`) instead of growing through a reallocation, and a new compiled chunk,
        each time the compaction outgrows them.

        ``row_capacity``, ``pair_capacity``, ``wall_capacity``: sizes for the scene's densest state, known from
        a previous run (as LIGGGHTS' ``neigh_modify one`` / ``page``): at least ``row_capacity`` slots per row,
        and tables of exactly ``pair_capacity`` pairs and ``wall_capacity`` particle-wall pairs while they hold
        the listed ones (cell lists only). A state that outgrows them is reallocated as usual, so a size that is
        too small costs a reallocation, never a contact. ``cell_capacity``: at least this many particles per
        grid cell (the estimate for a dense packing, 5 for the settle scene's cells of 2.2 R, is exceeded
        where a random bed happens to put 6 centres in one cell: a reallocation and a new compiled chunk
        mid-run, ~20 s of the 31k settle).
        """
        radius = np.asarray(radius)
        r_max = float(radius.max())
        skin = 0.2 * r_max if skin is None else float(skin)
        if not (np.isfinite(skin) and skin > 0):
            raise ValueError(f"skin must be finite and > 0 m; got {skin}")
        if capacity_multiplier < 1:
            raise ValueError(f"capacity_multiplier must be >= 1; got {capacity_multiplier}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}; got {backend!r}")
        if dense_fraction is not None and not 0 < dense_fraction < 1:
            raise ValueError(f"dense_fraction must be in (0, 1); got {dense_fraction}")
        for name, value in (("row_capacity", row_capacity), ("pair_capacity", pair_capacity), ("wall_capacity", wall_capacity),
                            ("cell_capacity", cell_capacity)):
            if value is not None and (int(value) != value or value < 1):
                raise ValueError(f"{name} must be a positive integer; got {value!r}")
        min_row = min_pairs = 0
        if dense_fraction is not None and backend == "cells" and not brute_force:
            longest, pairs = dense_neighbour_counts(position, radius, 2 * r_max + skin, dense_fraction, cell=cell)
            min_row, min_pairs = int(np.ceil(capacity_multiplier * longest)), int(np.ceil(capacity_multiplier * pairs))
        min_row = max(min_row, int(row_capacity or 0))
        common = dict(capacity_multiplier=capacity_multiplier, brute_force=brute_force, backend=backend, mean_radius=float(radius.mean()),
                      compact=compact, min_row=min_row, min_pairs=min_pairs, pair_capacity=int(pair_capacity or 0),
                      wall_capacity=int(wall_capacity or 0), min_cell=int(cell_capacity or 0))
        if cell is not None:
            from .cell import check

            check(cell, 2 * r_max + skin)
            fns = None
            if backend == "jax-md":
                partition, space = _jax_md()
                shape = jnp.asarray(cell.shape)
                disp, _ = space.periodic_general(shape, fractional_coordinates=True)
                # no cell list: jax-md 0.2.29's cell list in fractional coordinates misses pairs (measured: 37 of
                # ~400 contacts of a 150-sphere cell with 4 cells per side); candidates are all pairs at a rebuild
                fns = partition.neighbor_list(
                    disp, shape, 2 * r_max, dr_threshold=skin, capacity_multiplier=capacity_multiplier, format=partition.Dense,
                    fractional_coordinates=True, disable_cell_list=True,
                )
            return cls(2 * r_max, skin, box=None, periodic=True, _fns=fns, **common)
        box_lower = None
        if box is None:  # the particles' bounding box with a margin of R_max + skin/2 each side (far from the origin too)
            pos = np.asarray(position)
            box, box_lower = np.maximum(pos.max(0) - pos.min(0), 0) + 2 * r_max + skin, pos.min(0) - (r_max + 0.5 * skin)
        box = np.asarray(box, dtype=float)
        if box.ndim == 2:  # (lower, upper)
            if box.shape[0] != 2 or np.any(box[1] <= box[0]):
                raise ValueError(f"box must be an extent (dim,) or (lower, upper) with upper > lower; got {box.tolist()}")
            box, box_lower = box[1] - box[0], box[0]
        common["box_lower"] = None if box_lower is None else tuple(float(v) for v in box_lower)
        fns = None
        if backend == "jax-md":
            partition, space = _jax_md()
            disp, _ = space.free()
            fns = partition.neighbor_list(
                disp, jnp.asarray(box), 2 * r_max, dr_threshold=skin, capacity_multiplier=capacity_multiplier, format=partition.Dense
            )
        return cls(2 * r_max, skin, box=tuple(box.tolist()), periodic=False, _fns=fns, **common)

    def allocate(self, position: Array, extra_capacity: int = 0, cell=None, extra_pairs: int = 0, walls=None, radius=None,
                 extra_walls: int = 0, extra_cells: int = 0) -> NeighbourList:
        """A list for ``position``: K = head-room x the longest row + ``extra_capacity`` slots (a cell list's grid
        cells: head-room x the larger of today's occupancy and twice the densest packing, + ``extra_cells``).

        A compact cell list also gets a :class:`PairTable` (head-room x today's pairs +
        ``extra_pairs``) and, given the scene's ``walls`` and particle ``radius``, a
        :class:`WallTable` (head-room x today's near-wall pairs + ``extra_walls``).
        """
        if self.brute_force:
            return AllPairs.allocate(position)
        if self.periodic and cell is None:
            raise ValueError("this NeighbourSearch is periodic: allocate(position, cell=state.cell)")
        if self.backend == "cells":
            return _allocate_cells(self, position, extra_capacity, cell if self.periodic else None, extra_pairs, walls, radius, extra_walls,
                                   extra_cells)
        if self.periodic:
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


def per_pair(history: Array) -> bool:
    """Whether ``history`` is stored once per listed pair, (P, H), rather than per slot, (N, K, H) (static: its rank)."""
    return history.ndim == 2


def spread_pairs(pairs: "PairTable", seen_from_i: Array, seen_from_j: Array) -> Array:
    """(N, K, ...) per-slot values from per-pair values (P, ...) seen from either body.

    i's slot for j gets ``seen_from_i``, j's slot for i ``seen_from_j``, empty slots zero
    (``pairs.source`` indexes the concatenation [seen_from_i, seen_from_j, 0]).
    """
    if pairs.moved_to is not None:  # back to the order the table was built in, which ``source`` indexes
        seen_from_i, seen_from_j = seen_from_i[pairs.moved_to], seen_from_j[pairs.moved_to]
    pad = jnp.zeros((1,) + seen_from_i.shape[1:], seen_from_i.dtype)
    return jnp.concatenate([seen_from_i, seen_from_j, pad])[pairs.source]


def spread_walls(table: "WallTable", per_entry: Array) -> Array:
    """(N, W, ...) per particle-wall values from per-entry values (Q, ...) of a :class:`WallTable` (pairs not listed: zero)."""
    pad = jnp.zeros((1,) + per_entry.shape[1:], per_entry.dtype)
    return jnp.concatenate([per_entry, pad])[table.source]


def slot_history(pairs: "PairTable | None", history: Array) -> Array:
    """The per-slot view (N, K, H) of a contact history in either layout.

    A per-pair history (P, H) is spread to both slots of each pair: i's slot
    for j holds it as seen from i, j's slot for i reversed (the core models'
    history is the tangential spring displacement, odd under the exchange of
    i and j), empty slots zero. A per-slot history is returned as it is.
    """
    if not per_pair(history):
        return history
    return spread_pairs(pairs, history, -history)


def pair_history(pairs: "PairTable", history: Array) -> Array:
    """The per-pair layout (P, H) of a per-slot history (N, K, H): each pair's primary slot (padding rows zero)."""
    n, k = pairs.source.shape
    listed = pairs.slot < n * k
    flat = history.reshape((n * k,) + history.shape[2:])
    return jnp.where(listed[:, None], flat[jnp.where(listed, pairs.slot, 0)], 0.0)


def wall_slot_history(table: "WallTable | None", wall_history: Array) -> Array:
    """The (N, W, H) view of a wall-contact history in either layout: per :class:`WallTable` entry (Q, H),
    spread to its particle-wall pair (pairs not listed: zero), or already (N, W, H)."""
    if not per_pair(wall_history):
        return wall_history
    return spread_walls(table, wall_history)


def wall_table_history(table: "WallTable", wall_history: Array) -> Array:
    """The per-entry layout (Q, H) of an (N, W, H) wall-contact history (padding rows zero)."""
    n, w = table.source.shape
    listed = table.particle < n
    flat = wall_history.reshape((n * w,) + wall_history.shape[2:])
    return jnp.where(listed[:, None], flat[jnp.where(listed, table.particle * w + table.wall, 0)], 0.0)


def carry_wall_history(old: "WallTable | None", new: "WallTable | None", wall_history: Array) -> Array:
    """Carry a wall-contact history (either layout) from wall table ``old`` to the rebuilt or reallocated ``new``."""
    if not per_pair(wall_history):
        return wall_history
    return wall_table_history(new, wall_slot_history(old, wall_history))


def wall_table_changed(old: "WallTable", new: "WallTable") -> Array:
    """Whether the entries of wall table ``new`` differ from ``old``'s (then the history rows must move)."""
    return _any_in_batch(jnp.any(old.particle != new.particle) | jnp.any(old.wall != new.wall))


def carry_history(old, new, history: Array) -> Array:
    """Carry ``history`` (either layout) from list ``old`` to the rebuilt or reallocated list ``new``.

    Per slot: :func:`remap_history`. Per pair: spread to ``old``'s slots,
    remapped row by row, then read at ``new``'s primary slots, so each
    contact keeps its history exactly (a pair no longer listed loses it).
    """
    if not per_pair(history):
        return remap_history(old.idx, new.idx, history)
    return pair_history(new.pairs, remap_history(old.idx, new.idx, slot_history(old.pairs, history)))


def update_periodic(nbrs: NeighbourList, position: Array, history: Array, cell, reach: float, skin: float, walls=None, radius=None):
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
    if isinstance(nbrs, CellList):
        return _update_cells(nbrs, position, history, cell, walls, radius)
    s = cell.fractional(position)
    inner = nbrs.inner
    du = s - inner.reference_position
    du = transform(cell.shape, du - jnp.round(du))
    strain = cell.shape @ inverse(nbrs.reference_shape) - jnp.eye(cell.dim)
    moved = _moved_beyond(du, 0.5 * (skin - jnp.sqrt(jnp.sum(strain * strain)) * reach))
    # a reference half a cell away makes jax-md rebuild on this update
    forced = inner.set(reference_position=jnp.where(moved, jnp.mod(inner.reference_position + 0.5, 1.0), inner.reference_position))
    new_inner = forced.update(s, box=cell.shape)
    built = jnp.any(new_inner.reference_position != forced.reference_position)
    new = PeriodicList(new_inner, jnp.where(built, cell.shape, nbrs.reference_shape))
    history = jax.lax.cond(built, lambda h: remap_history(nbrs.idx, new.idx, h), lambda h: h, history)
    return new, history


def update(nbrs: NeighbourList, position: Array, history: Array, walls=None, radius=None):
    """Update the list for ``position`` and remap ``history`` if it was rebuilt.

    ``walls`` and ``radius`` keep a list's :class:`WallTable` current (ignored without one).
    """
    if isinstance(nbrs, CellList):
        return _update_cells(nbrs, position, history, None, walls, radius)
    new = nbrs.update(position)
    if isinstance(nbrs, AllPairs):
        return new, history
    history = jax.lax.cond(rebuilt(nbrs, new), lambda h: remap_history(nbrs.idx, new.idx, h), lambda h: h, history)
    return new, history
