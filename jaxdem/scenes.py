"""Ready-made scenes: the settle benchmark and two-body impacts.

Each function returns ``(system, state, search)`` ready for :func:`jaxdem.init`.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .contact import ContactModel, Hertz, Mindlin
from .materials import Materials
from .neighbours import NeighbourSearch
from .simulate import System
from .state import State, box_walls

SETTLE_RADIUS = 1.0e-3
SETTLE_DENSITY = 2500.0
SETTLE_SPACING = 2.2 * SETTLE_RADIUS
SETTLE_SPEED = 0.01
#: neighbour-table sizes of the settled bed, per the settle benchmark's measured end state (docs/performance.md:
#: the settled 8k pack lists 3.39-3.42 N pairs, the 250-sphere default scene 2.6 N and at most 9 neighbours a
#: particle): row slots, and pair-table entries per particle. A settle config is sized with them from the start
#: (LIGGGHTS' ``neigh_modify one`` / ``page``), so its fall does not outgrow the lattice's sizes twice.
SETTLED_ROW_CAPACITY = 16
SETTLED_PAIRS_PER_PARTICLE = 3.75
#: places per grid cell (of width 2.2 R) for the settled bed: the dense-packing estimate gives 5, and the 31k float32
#: settle filled a cell with 6 at step ~7,000 (a reallocation and a new compiled chunk mid-run; docs/performance.md)
SETTLED_CELL_CAPACITY = 6


def settle_lattice(a: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Initial positions and velocities of the settle benchmark (shared/BENCHMARKS.md).

    Simple cubic lattice a x a x 2a at spacing 2.2 R, z slowest; velocity
    components uniform in [-0.01, 0.01] m/s from ``numpy.random.default_rng(1000 + a)``.
    Bit-identical to the peers' ``gen_init.py``.

    Returns:
      position (N, 3), velocity (N, 3), box width W = a s.
    """
    b = 2 * a
    i, j, k = np.meshgrid(np.arange(a), np.arange(a), np.arange(b), indexing="ij")
    order = np.lexsort((i.ravel(), j.ravel(), k.ravel()))
    s = SETTLE_SPACING
    pos = np.column_stack([(i.ravel()[order] + 0.5) * s, (j.ravel()[order] + 0.5) * s, (k.ravel()[order] + 0.5) * s])
    vel = np.random.default_rng(1000 + a).uniform(-SETTLE_SPEED, SETTLE_SPEED, size=(pos.shape[0], 3))
    return pos, vel, a * s


def settle_box(a: int) -> list[float]:
    """Extent of the settle scene's cell grid: the box floor W x W and the initial height 2 a s."""
    width = a * SETTLE_SPACING
    return [width, width, 2 * a * SETTLE_SPACING]


def settle(a: int = 8, dt: float = 1.0e-5, dtype=jnp.float64, track_energy: bool = False, skin: float = 2.0e-4, capacity_multiplier: float = 1.25,
           row_capacity: int | None = None, pair_capacity: int | None = None, wall_capacity: int | None = None,
           cell_capacity: int | None = None):
    """The settle benchmark: a x a x 2a spheres falling into an open box (N = 2 a^3).

    Hertz + Mindlin with history, E = 5 MPa, nu = 0.3, e = 0.5, mu = 0.5,
    walls of the same material, g = -9.81 z, dt = 1e-5 s, skin 0.2 R. ``row_capacity``, ``pair_capacity``,
    ``wall_capacity``, ``cell_capacity``: the neighbour list's sizes (:meth:`NeighbourSearch.for_particles`; default: grown
    as the pack forms).
    """
    pos, vel, width = settle_lattice(a)
    mats = Materials.create(5.0e6, 0.3, SETTLE_DENSITY, friction=0.5, restitution=0.5)
    walls = box_walls([0.0, 0.0, 0.0], [width, width, 0.0], open_top=True)
    state = State.create(jnp.asarray(pos, dtype), SETTLE_RADIUS, mats, velocity=jnp.asarray(vel, dtype), walls=walls)
    state = _cast(state, dtype)
    system = System(ContactModel(Hertz(), Mindlin()), _cast(mats, dtype), jnp.asarray(dt, dtype), gravity=jnp.asarray([0.0, 0.0, -9.81], dtype), track_energy=track_energy)
    search = NeighbourSearch.for_particles(pos, np.full(len(pos), SETTLE_RADIUS), skin=skin, capacity_multiplier=capacity_multiplier, box=settle_box(a),
                                           row_capacity=row_capacity, pair_capacity=pair_capacity, wall_capacity=wall_capacity,
                                           cell_capacity=cell_capacity)
    return system, state, search


def _cast(tree, dtype):
    import jax

    return jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, tree)
