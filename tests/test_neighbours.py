"""The sorted cell grid (neighbours.CellList) against brute force, jax-md, and its overflow flags."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import neighbours as nl
from jaxdem.cell import Cell


def listed(idx) -> set:
    idx = np.asarray(idx)
    n = idx.shape[0]
    return {(i, int(j)) for i, row in enumerate(idx) for j in row if j < n}


def within(x, reach, cell=None) -> set:
    d = x[:, None, :] - x[None, :, :]
    if cell is not None:
        d = np.asarray(cell.minimum_image(jnp.asarray(d)))
    r = np.linalg.norm(d, axis=-1)
    n = len(x)
    return {(i, j) for i in range(n) for j in range(n) if i != j and r[i, j] < reach}


def random_radii(rng, n, ratio=5.0):
    return rng.uniform(1.0, ratio, n) * 1e-3 / ratio


@pytest.mark.parametrize("dim", [2, 3])
def test_free_space_grid_lists_exactly_the_pairs_within_reach(dim):
    """Polydisperse (size ratio 5), some particles outside the grid's box: the list is the brute-force set."""
    rng = np.random.default_rng(dim)
    n = 300
    r = random_radii(rng, n)
    side = 0.012 if dim == 3 else 0.03
    x = rng.uniform(-0.2 * side, 1.2 * side, (n, dim))  # the box below is [0, side]^dim
    search = jd.NeighbourSearch.for_particles(x, r, box=[side] * dim)
    nbrs = search.allocate(jnp.asarray(x))
    assert isinstance(nbrs, nl.CellList) and min(nbrs.grid) >= 3
    assert not bool(nbrs.did_buffer_overflow)
    assert listed(nbrs.idx) == within(x, search.cutoff + search.skin)
    reference = jd.NeighbourSearch.for_particles(x, r, box=[side] * dim, backend="jax-md").allocate(jnp.asarray(x))
    assert listed(reference.idx) == listed(nbrs.idx)


@pytest.mark.parametrize("dim,shear", [(2, 0.0), (2, 0.4), (3, 0.3)])
def test_periodic_grid_lists_the_minimum_image_pairs_of_a_sheared_cell(dim, shear):
    rng = np.random.default_rng(10 + dim)
    n = 250
    r = random_radii(rng, n, ratio=2.0)
    side = 0.012 if dim == 3 else 0.03
    h = np.diag([side] * dim)
    h[0, -1] = shear * side
    cell = Cell.create(h)
    x = rng.uniform(0, 1, (n, dim)) @ h.T
    search = jd.NeighbourSearch.for_particles(x, r, cell=cell)
    nbrs = search.allocate(jnp.asarray(x), cell=cell)
    assert not bool(nbrs.did_buffer_overflow)
    assert listed(nbrs.idx) == within(x, search.cutoff + search.skin, cell)


def test_periodic_grid_of_fewer_than_three_cells_lists_each_pair_once():
    """A cell 2.5 reaches wide: 2 grid cells per axis, the offsets -1 and +1 are the same cell."""
    rng = np.random.default_rng(3)
    r = np.full(40, 1e-3)
    cell = Cell.create([5.6e-3, 5.6e-3, 5.6e-3])
    x = rng.uniform(0, 5.6e-3, (40, 3))
    search = jd.NeighbourSearch.for_particles(x, r, cell=cell)
    nbrs = search.allocate(jnp.asarray(x), cell=cell)
    assert nbrs.grid == (2, 2, 2)
    rows = np.asarray(nbrs.idx)
    for row in rows:
        real = row[row < 40]
        assert len(real) == len(set(real.tolist()))
    assert listed(nbrs.idx) == within(x, search.cutoff + search.skin, cell)


@pytest.mark.parametrize("periodic", [True, False])
def test_wide_cells_and_rows_are_counted_alike_unrolled_and_by_cumsum(periodic, monkeypatch):
    """Cells and rows wider than ``UNROLLED_PLACES`` are counted by a cumsum, narrower ones by unrolled adds:
    both give the same rows in the same order and the same pair table (slots, mirrors, sources), bit for bit."""
    rng = np.random.default_rng(7)
    n = 60
    r = rng.uniform(0.8e-3, 1.2e-3, n)
    side = 9e-3 if periodic else 6e-3  # 2 x 2 x 2 grid cells either way
    cell = Cell.create([side] * 3) if periodic else None
    x = rng.uniform(0, side, (n, 3))
    search = jd.NeighbourSearch.for_particles(x, r, cell=cell, box=None if periodic else [side] * 3, capacity_multiplier=3.5)
    nb = search.allocate(jnp.asarray(x), cell=cell)
    shape = None if cell is None else cell.shape
    frac = jnp.asarray(x) if cell is None else cell.fractional(jnp.asarray(x))
    k, capacity = nb.idx.shape[1], 4 * n
    assert nb.cell_capacity > nl.UNROLLED_PLACES and k > nl.UNROLLED_PLACES, "narrow cells and rows: the test tests nothing"
    wide, out = nl.UNROLLED_PLACES, []
    for places in (10**6, 0):  # every width unrolled, then every width by cumsum
        monkeypatch.setattr(nl, "UNROLLED_PLACES", places)
        count, rows, _ = jax.jit(lambda x: nl._search(nb, x, shape, k))(frac)  # a fresh trace per setting
        table = jax.jit(lambda idx: nl.pair_table(idx, capacity))(rows)
        out.append((count, rows, table.slot, table.source, table.full))
    assert int(np.asarray(out[0][0]).max()) > wide // 4  # rows with many neighbours were counted
    for a, b in zip(*out):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert listed(out[1][1]) == within(x, search.cutoff + search.skin, cell)


def test_full_cells_and_rows_are_flagged():
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 0.02, (200, 3))
    r = np.full(200, 1e-3)
    nbrs = jd.NeighbourSearch.for_particles(x, r, box=[0.02] * 3).allocate(jnp.asarray(x))
    crowded = jnp.asarray(0.02 * 0.5 + 0.15 * (x - 0.01))  # everything squeezed into a few cells
    rebuilt = nl._build(nbrs, crowded, None)
    assert bool(rebuilt.full) and bool(rebuilt.cell_full) and bool(rebuilt.did_buffer_overflow)
    slots, _, _, cells = nl.grown_capacity(rebuilt, 0, 0, 0, 0)
    assert slots >= 4 and cells >= 1  # a full cell asks for more places per cell, not only longer rows
    search = jd.NeighbourSearch.for_particles(x, r, box=[0.02] * 3)
    assert search.allocate(jnp.asarray(x), extra_cells=cells).cell_capacity == nbrs.cell_capacity + cells
    assert not bool(nl._build(nbrs, jnp.asarray(x), None).cell_full)
    # a scene's own cell capacity is a floor (the estimate wins above it); extra places are added to it
    floor = nbrs.cell_capacity + 3
    sized = jd.NeighbourSearch.for_particles(x, r, box=[0.02] * 3, cell_capacity=floor)
    assert sized.allocate(jnp.asarray(x)).cell_capacity == floor
    assert sized.allocate(jnp.asarray(x), extra_cells=2).cell_capacity == floor + 2
    assert jd.NeighbourSearch.for_particles(x, r, box=[0.02] * 3, cell_capacity=1).allocate(jnp.asarray(x)).cell_capacity == nbrs.cell_capacity
    with pytest.raises(ValueError, match="cell_capacity"):
        jd.NeighbourSearch.for_particles(x, r, cell_capacity=0)


def test_shrunken_periodic_cell_makes_the_grid_too_fine():
    rng = np.random.default_rng(5)
    side = 0.02
    cell = Cell.create([side] * 3)
    x = rng.uniform(0, side, (100, 3))
    nbrs = jd.NeighbourSearch.for_particles(x, np.full(100, 1e-3), cell=cell).allocate(jnp.asarray(x), cell=cell)
    ok = nl._build(nbrs, nbrs.reference_position, cell.shape * 0.95)
    small = nl._build(nbrs, nbrs.reference_position, cell.shape * 0.85)  # below 1 / (1 + grid_margin)
    assert not bool(ok.too_fine) and bool(small.too_fine)


def test_shared_rebuild_keeps_one_branch_and_the_results_under_vmap():
    """vmap over two restitutions of a small pile: per-member results equal the unbatched runs, and with
    shared_rebuild the rebuild stays a lax.cond (no select of both branches)."""
    rng = np.random.default_rng(6)
    g = np.stack(np.meshgrid(np.arange(3), np.arange(4), np.arange(5), indexing="ij"), -1).reshape(-1, 3)
    x = 1.5e-3 + 2.2e-3 * g + rng.uniform(-2e-4, 2e-4, g.shape)
    n = len(x)
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=0.4, restitution=0.5)
    state = jd.State.create(x, 4e-4, mats, walls=jd.box_walls([0, 0, 0], [0.01, 0.01, 0.02]))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(2e-6), gravity=jnp.asarray([0.0, 0.0, -9.81]))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, np.full(n, 4e-4), box=[0.01, 0.01, 0.02]))

    def final(e):
        sys_e = system.replace(materials=system.materials.replace(restitution=system.materials.restitution * 0 + e))
        return jd.rollout(sys_e, sim, 400).state.position

    es = jnp.asarray([0.3, 0.8])

    def batched(e):
        with nl.shared_rebuild(("batch",)):
            return final(e)

    vm = jax.vmap(batched, axis_name="batch")
    jaxpr = str(jax.make_jaxpr(vm)(es))
    assert "cond[" in jaxpr
    out = jax.jit(vm)(es)
    for k, e in enumerate(es):
        np.testing.assert_allclose(out[k], jax.jit(final)(e), rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_dense_neighbour_counts_of_a_compressed_lattice(dim):
    """A simple cubic (square) lattice of spacing 4r compressed to the touching lattice's fraction (spacing 2r):
    within reach 2.2r each site has its 2 dim face neighbours (the next, at 2 sqrt(2) r, is out of reach)."""
    r, m = 1.0, 4
    sites = np.stack(np.meshgrid(*[np.arange(m)] * dim, indexing="ij"), -1).reshape(-1, dim) * 4.0 + 2.0
    touching = np.pi / 4 if dim == 2 else np.pi / 6
    cell = Cell.create([4.0 * m] * dim)
    assert nl.dense_neighbour_counts(sites, np.full(len(sites), r), 2.2 * r, touching, cell=cell) == (2 * dim, dim * len(sites))
    # a free packing is compressed about its centroid: the interior sites keep all their face neighbours
    # (volume: the bounding box, side 4 (m - 1) + 2 r = 2 (2 m - 1) r; halved to the touching spacing 2 r)
    longest, pairs = nl.dense_neighbour_counts(sites, np.full(len(sites), r), 2.2 * r, touching * (2 * m / (2 * m - 1)) ** dim)
    assert longest == 2 * dim and pairs == dim * m ** (dim - 1) * (m - 1)
    # already denser than the target: counted as it is (never expanded), i.e. nothing within reach at spacing 4r
    assert nl.dense_neighbour_counts(sites, np.full(len(sites), r), 2.2 * r, 1e-3, cell=cell) == (0, 0)
    search = jd.NeighbourSearch.for_particles(sites, np.full(len(sites), r), skin=0.2 * r, cell=cell, dense_fraction=touching)
    assert search.min_row == int(np.ceil(1.25 * 2 * dim)) and search.min_pairs == int(np.ceil(1.25 * dim * len(sites)))
    assert search.allocate(jnp.asarray(sites), cell=cell).idx.shape[1] == search.min_row  # a loose lattice gets the dense rows
    with pytest.raises(ValueError, match="dense_fraction"):
        jd.NeighbourSearch.for_particles(sites, np.full(len(sites), r), cell=cell, dense_fraction=1.2)


@pytest.mark.parametrize("translation", [0.0, 50.0])
def test_rebuild_test_holds_for_the_closest_unlisted_pair(translation):
    """Two spheres just beyond reach, unlisted, moving head-on by skin / 2 each (plus a common translation of
    ``translation`` skins, which the test subtracts): the list is kept exactly while their distance cannot have
    reached the cutoff, and rebuilt just beyond; a third sphere standing still bounds the translation it allows."""
    r, skin = 1e-3, 2e-4
    x = np.array([[0.0, 0.0, 0.0], [2 * r + skin + 1e-9, 0.0, 0.0]])
    search = jd.NeighbourSearch.for_particles(x, np.full(2, r), skin=skin)
    nb = search.allocate(jnp.asarray(x))
    assert listed(nb.idx) == set()
    shift = translation * skin * np.array([0.0, 1.0, 0.0])
    for s, stale in ((0.5 * (1 - 1e-6), False), (0.5 * (1 + 1e-6), True)):
        u = np.array([[s * skin, 0.0, 0.0], [-s * skin, 0.0, 0.0]]) + shift
        assert bool(nl.needs_rebuild(nb, jnp.asarray(x + u))) is stale
    x3 = np.vstack([x, [[0.0, 10 * r, 0.0]]])
    nb3 = jd.NeighbourSearch.for_particles(x3, np.full(3, r), skin=skin).allocate(jnp.asarray(x3))
    carried = lambda t: jnp.asarray(x3 + np.array([[t, 0, 0], [t, 0, 0], [0, 0, 0]]) * skin)
    assert not bool(nl.needs_rebuild(nb3, carried(0.99)))  # the centre of the box halves the spread
    assert bool(nl.needs_rebuild(nb3, carried(1.01)))  # the pair (0, 2) may have closed by more than the skin


@pytest.mark.parametrize("box", ["none", "lower-upper"])
def test_the_grid_follows_a_scene_far_from_the_origin(box):
    """The cell grid starts at the particles' (or the given box's) lower corner, not at min(x, 0): a lattice
    2 m from the origin gets the grid and cell capacity it gets at the origin (before: every particle in the
    grid's last cells, a capacity of 2,160 for these 1,728 spheres)."""
    r = 1e-3
    sites = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3)
    lists = []
    for offset in (0.0, 2.0):
        x = (sites + 0.5) * 2.1 * r + offset  # nearest neighbours inside the reach 2.2 r, the next ones outside
        kw = {} if box == "none" else dict(box=np.stack([np.full(3, offset), np.full(3, offset + 12 * 2.1 * r)]))
        lists.append(jd.NeighbourSearch.for_particles(x, np.full(len(x), r), **kw).allocate(jnp.asarray(x)))
    near, far = lists
    assert far.grid == near.grid and far.cell_capacity == near.cell_capacity < 20
    np.testing.assert_allclose(np.asarray(far.origin) - 2.0, np.asarray(near.origin), atol=1e-12)
    np.testing.assert_array_equal(np.sort(np.asarray(far.idx), axis=1), np.sort(np.asarray(near.idx), axis=1))
