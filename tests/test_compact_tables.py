"""The compact pair and wall tables (neighbours.PairTable, WallTable) against the per-slot path they replace."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import errors, forces, neighbours as nl, simulate
from helpers import random_cluster


def _scene(dim, n=80, seed=0, walls=True, lid_speed=0.0):
    x, r, side = random_cluster(n, dim, key=seed, polydispersity=2.0, packing=0.5 if dim == 2 else 0.35)
    mats = jd.Materials.create([5e6, 2e7], [0.3, 0.25], [2500.0, 2000.0], friction=[0.5, 0.3], restitution=[0.5, 0.8])
    rng = np.random.default_rng(seed + 1)
    planes = None
    if walls:
        planes = jd.box_walls(np.zeros(dim), np.full(dim, side))
        velocity = np.zeros((2 * dim, dim))
        velocity[-1, -1] = -lid_speed  # the upper wall of the last axis moves in
        planes = planes.replace(velocity=jnp.asarray(velocity))
    state = jd.State.create(
        x, r, mats, material=rng.integers(0, 2, n), velocity=rng.normal(0, 0.05, (n, dim)),
        angular_velocity=rng.normal(0, 20.0, (n, 1 if dim == 2 else 3)), walls=planes,
    )
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1e-6), jnp.asarray(np.eye(dim)[-1] * -9.81))
    return system, state


def _pair(system, state, compact, **kw):
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, compact=compact, **kw)
    return jd.init(system, state, search, check=False)


@pytest.mark.parametrize("dim", [2, 3])
def test_compact_run_equals_per_slot_run(dim):
    """Same trajectory, forces, torques, particle and wall histories as the per-slot path, through rebuilds."""
    system, state = _scene(dim, lid_speed=0.5)
    a, b = _pair(system, state, True), _pair(system, state, False)
    assert a.neighbours.pairs is not None and a.neighbours.walls is not None
    assert b.neighbours.pairs is None and b.neighbours.walls is None
    assert a.neighbours.pairs.capacity < a.neighbours.idx.size // 2  # fewer evaluations than slots
    assert a.neighbours.walls.capacity < state.count * state.walls.count
    ref = np.asarray(a.neighbours.reference_position)
    a, _ = jd.run(system, a, 600)
    b, _ = jd.run(system, b, 600)
    assert not np.array_equal(ref, np.asarray(a.neighbours.reference_position)), "the list was never rebuilt"
    scale = float(np.abs(b.state.force).max())
    np.testing.assert_allclose(a.state.position, b.state.position, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.state.force, b.state.force, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(a.state.torque, b.state.torque, rtol=0, atol=1e-9 * float(np.abs(b.state.torque).max()))
    assert a.history.shape == (a.neighbours.pairs.capacity, dim) and b.history.shape == b.neighbours.idx.shape + (dim,)  # per pair / per slot
    np.testing.assert_allclose(jd.slot_history(a), b.history, rtol=0, atol=1e-9 * float(np.abs(b.history).max()))
    assert a.wall_history.shape == (a.neighbours.walls.capacity, dim) and b.wall_history.ndim == 3  # per table entry / per pair
    np.testing.assert_allclose(jd.wall_slot_history(a), b.wall_history, rtol=0, atol=1e-9 * float(np.abs(b.wall_history).max()))
    np.testing.assert_allclose(a.wall_force, b.wall_force, rtol=0, atol=1e-9 * scale)
    assert float(np.abs(b.wall_history).max()) > 0 and float(np.abs(b.history).max()) > 0  # contacts with history were compared


def test_per_slot_outputs_are_the_mirrored_pairs():
    """Every per-slot output gathered from the table equals the contact evaluated in that slot."""
    system, state = _scene(3, walls=False, seed=3)
    sim = _pair(system, state, True)
    sim, _ = jd.run(system, sim, 200)  # tangential history in the slots
    pairs = sim.neighbours.pairs
    listed = np.asarray(pairs.slot) < sim.neighbours.idx.size
    k = sim.neighbours.idx.shape[1]
    i, j = np.asarray(pairs.slot)[listed] // k, np.asarray(sim.neighbours.idx).reshape(-1)[np.asarray(pairs.slot)[listed]]
    assert np.all(i < j) and len(set(zip(i, j))) == len(i)  # each pair once, from its lower index
    assert len(i) == int(np.sum(np.asarray(sim.neighbours.idx) < state.count)) // 2
    compact = forces.particle_contacts(system, sim.state, sim.neighbours.idx, sim.history, system.dt, pairs)
    per_slot = forces.particle_contacts(system, sim.state, sim.neighbours.idx, jd.slot_history(sim), system.dt)
    assert int(np.sum(np.asarray(per_slot.overlap) > 0)) > 10  # contacts, not only listed pairs
    for name in per_slot._fields:
        want, got = getattr(per_slot, name), getattr(compact, name)
        if want is None:
            continue
        scale = max(float(np.abs(want).max()), 1e-300)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * scale, err_msg=name)


def test_per_pair_history_round_trips_and_is_refused_by_the_per_slot_path():
    """The per-pair layout spreads to mirrored slots and back; a history in the wrong layout is a clear error."""
    system, state = _scene(3, walls=False, seed=3)
    sim = _pair(system, state, True)
    sim, _ = jd.run(system, sim, 200)
    pairs, idx = sim.neighbours.pairs, np.asarray(sim.neighbours.idx)
    per_slot = np.asarray(jd.slot_history(sim))
    assert np.abs(per_slot).max() > 0
    for i, k in zip(*np.nonzero(idx < state.count)):  # slot (i, k) and its mirror (j, k') hold opposite springs
        j = idx[i, k]
        np.testing.assert_array_equal(per_slot[j, list(idx[j]).index(i)], -per_slot[i, k])
    np.testing.assert_array_equal(nl.pair_history(pairs, per_slot), sim.history)
    with pytest.raises(ValueError, match=r"history must be \(N, K, H\) per slot"):
        forces.particle_contacts(system, sim.state, sim.neighbours.idx, sim.history, 0.0)


def test_a_moving_wall_rebuilds_the_wall_table():
    """A listed-out particle-wall gap was at least the skin and closes by at most max |u| + max |d_wall|: the
    table is rebuilt when that sum passes the skin (a lid moving in alone 1.1 skin, or 0.8 skin while the
    particles moved 0.3), kept below it (0.9 skin alone), so its new contacts are never missed."""
    system, state = _scene(3, n=60, seed=2, lid_speed=0.0)
    skin = 0.2 * float(state.radius.max())
    sim = _pair(system, state, True)
    table = sim.neighbours.walls
    lid = lambda f: state.walls.replace(point=state.walls.point.at[-1, -1].add(-f * skin))  # the lid moves in by f skins
    shifted = state.position + jnp.asarray([0.3 * skin, 0.0, 0.0])  # every particle 0.3 skin sideways (the pairs hold)
    for position, walls, due in ((state.position, lid(1.1), True), (shifted, lid(0.8), True), (state.position, lid(0.9), False)):
        new, _ = nl.update(sim.neighbours, position, sim.history, walls, state.radius)
        if due:
            np.testing.assert_allclose(new.walls.reference_point, walls.point)
            assert not np.array_equal(np.asarray(new.walls.source), np.asarray(table.source))
        else:
            np.testing.assert_array_equal(new.walls.reference_point, table.reference_point)  # within the skin: no rebuild


def test_table_overflow_is_recovered_without_losing_steps():
    """Tables sized for a loose state overflow as it compacts; the runner reallocates and re-runs the chunk."""
    system, state = _scene(3, n=100, seed=5, walls=False)
    system = system.replace(dt=jnp.asarray(2e-6))
    centre = state.position.mean(0)
    state = state.replace(position=centre + 1.15 * (state.position - centre), velocity=-(state.position - centre) * 100.0)
    tight = _pair(system, state, True, capacity_multiplier=1.0)
    roomy = _pair(system, state, False, capacity_multiplier=4.0)
    p0 = tight.neighbours.pairs.capacity
    tight, ta = jd.run(system, tight, 1000, record_every=250, record=("position",))
    roomy, tb = jd.run(system, roomy, 1000, record_every=250, record=("position",))
    assert tight.neighbours.pairs.capacity > p0, "the pair table never overflowed: the test does not test anything"
    assert not nl.capacity_overflow(tight.neighbours)
    np.testing.assert_allclose(ta["position"], tb["position"], rtol=0, atol=1e-12)


def test_compact_errors_name_the_particle(monkeypatch):
    """The per-pair error checks report the same bit and particle as the per-slot ones, also when the pair table
    is evaluated in blocks and the checks are reduced block by block (the first particle is the minimum over
    the blocks: a second deep pair sits in a later block)."""
    system, state = _scene(3, n=40, seed=4, walls=False)
    x = np.asarray(state.position).copy()
    x[7] = x[3] + np.array([0.6, 0, 0]) * float(state.radius[3] + state.radius[7])  # pair (3, 7) overlaps by far more than R/2
    x[38] = x[30] + np.array([0, 0.6, 0]) * float(state.radius[30] + state.radius[38])  # and (30, 38)
    state = state.replace(position=jnp.asarray(x))
    for compact, block in ((True, None), (False, None), (True, 8)):
        sim = _pair(system, state, compact)
        if block is not None:
            monkeypatch.setattr(forces, "PAIR_BLOCK", block)
            monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)
            slot = np.asarray(sim.neighbours.pairs.slot)
            first = slot // sim.neighbours.idx.shape[1]
            assert sim.neighbours.pairs.capacity >= 4 * block
            assert {3, 30} <= set(first[slot < sim.neighbours.idx.size].tolist())
            assert int(np.flatnonzero(first == 30)[0]) // block > int(np.flatnonzero(first == 3)[0]) // block  # other blocks
        with pytest.raises(jd.SimulationError) as info:
            jd.run(system, sim, 10)
        assert info.value.code & errors.EXCESSIVE_OVERLAP and info.value.particle == 3 and info.value.step == 1


def test_a_table_evaluated_in_blocks_is_allocated_in_whole_blocks(monkeypatch):
    """A pair table long enough to be evaluated in blocks gets a whole number of blocks at allocation (so that
    no step pads it and cuts its outputs back); a shorter one keeps the size the usual rule gives."""
    system, state = _scene(3, n=100, seed=5)
    usual = _pair(system, state, True).neighbours.pairs.capacity
    block = 11
    assert usual % block != 0
    monkeypatch.setattr(forces, "PAIR_BLOCK", block)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", usual)
    sim = _pair(system, state, True)
    assert sim.neighbours.pairs.capacity == -(-usual // block) * block
    grown = simulate.reallocate(sim, 0, sim.neighbours.pairs.capacity, 0)  # a reallocation too
    assert grown.neighbours.pairs.capacity % block == 0 and grown.neighbours.pairs.capacity > sim.neighbours.pairs.capacity
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", usual + 1)
    assert _pair(system, state, True).neighbours.pairs.capacity == usual


def _young_loss(system, sim, steps=40):
    """Loss of a rollout against log E (the end heights and wall forces) and its end state: a new function per call,
    so each use is traced afresh under the block size patched at that time."""
    def loss(log_e):
        end = simulate.rollout(system.replace(materials=system.materials.replace(young=jnp.exp(log_e))), sim, steps)
        return jnp.sum(end.state.position[:, -1]) + jnp.sum(end.wall_force), end

    return jax.jit(jax.value_and_grad(loss, has_aux=True))


@pytest.fixture(scope="module")
def graded_rollout():
    """A 40-step 3D rollout on the compact tables (moving lid, friction, two materials) and its gradient against
    log E, the table evaluated whole: the reference of the per-slot and the blocked gradients below."""
    system, state = _scene(3, n=40, seed=3, lid_speed=0.5)
    sim = _pair(system, state, True)
    assert "scan" not in str(jax.make_jaxpr(lambda h: forces._pairs_in_blocks(system, sim.state, sim.neighbours.idx, sim.neighbours.pairs.slot,
                                                                              h, system.dt))(sim.history)), "not one evaluation"
    (_, end), grad = _young_loss(system, sim)(jnp.log(system.materials.young))
    assert float(np.abs(np.asarray(end.history)).max()) > 0, "no tangential history: the tests test nothing"
    assert float(np.abs(grad).max()) > 0
    return system, state, sim, end, grad


def test_gradient_through_compact_tables_matches_per_slot(graded_rollout):
    """jax.grad through a rollout on the compact tables equals the per-slot path's."""
    system, state, _, _, g_compact = graded_rollout
    _, g_slots = _young_loss(system, _pair(system, state, False))(jnp.log(system.materials.young))
    np.testing.assert_allclose(g_compact, g_slots, rtol=1e-9, atol=1e-12 * float(np.abs(g_slots).max()))


def test_energy_ledger_on_compact_tables_matches_per_slot():
    """The dissipated and boundary work booked once per listed pair equal the per-slot ledger (moving lid, friction, dashpots)."""
    system, state = _scene(3, n=60, seed=7, lid_speed=0.5)
    system = system.replace(track_energy=True)
    a, b = _pair(system, state, True), _pair(system, state, False)
    a, _ = jd.run(system, a, 400)
    b, _ = jd.run(system, b, 400)
    for name in ("normal_damping", "tangential_damping", "tangential_spring_work", "boundary_work"):
        want, got = float(getattr(b.ledger, name)), float(getattr(a.ledger, name))
        assert want != 0.0, name
        np.testing.assert_allclose(got, want, rtol=1e-9, err_msg=name)


def test_evaluated_once_is_the_function_and_poisons_a_broken_invariant():
    """The XLA:CPU fusion boundary returns fn's value (also under jvp and vmap) and NaN if its witness is negative."""
    from jaxdem._fusion import evaluated_once

    fn = lambda x, n: (jnp.sin(x) * n, n + 1)
    x = jnp.linspace(0.0, 1.0, 512)
    y, m = jax.jit(lambda x: evaluated_once(fn, (x, 2), jnp.asarray(0)))(x)
    np.testing.assert_array_equal(y, jnp.sin(x) * 2)
    assert int(m) == 3
    bad, m = jax.jit(lambda x: evaluated_once(fn, (x, 2), jnp.asarray(-1)))(x)
    assert np.all(np.isnan(bad)) and int(m) == 0  # caught by the runner's non-finite check, never zero forces
    t = jax.jvp(lambda x: evaluated_once(fn, (x, 2), jnp.asarray(0))[0], (x,), (jnp.ones_like(x),))[1]
    np.testing.assert_allclose(t, 2 * jnp.cos(x), rtol=1e-15)
    batched = jax.vmap(lambda x, w: evaluated_once(fn, (x, 2), w)[0])(jnp.stack([x, x]), jnp.asarray([0, 3]))
    np.testing.assert_array_equal(batched, jnp.stack([jnp.sin(x) * 2] * 2))
    g = jax.grad(lambda x: jnp.sum(evaluated_once(fn, (x, 2), jnp.asarray(0))[0]))(x)
    np.testing.assert_allclose(g, 2 * jnp.cos(x), rtol=1e-15)
    hlo = jax.jit(lambda x: evaluated_once(fn, (x, 2), jnp.asarray(x.shape[0]) - x.astype(int)[0])).lower(x).compile().as_text()
    assert "conditional(" in hlo  # the boundary that keeps fn's outputs materialised
    small = jax.jit(lambda x: evaluated_once(fn, (x, 2), jnp.asarray(-1))[0])
    np.testing.assert_array_equal(small(x[:7]), jnp.sin(x[:7]) * 2)  # below SMALLEST elements: fn called directly


def test_evaluated_once_stays_a_conditional_in_a_shared_rebuild_batch():
    """Inside shared_rebuild (calibrate.sweep) a batched witness is reduced over the batch, so no select of both branches."""
    from jaxdem._fusion import evaluated_once

    fn = lambda x: jnp.sin(x) * 3
    x = jnp.linspace(0.0, 1.0, 3 * 512).reshape(3, 512)
    f = jax.vmap(lambda x, w: evaluated_once(fn, (x,), w), axis_name="b")
    w = jnp.asarray([0, 1, 2])
    with nl.shared_rebuild(("b",)):
        g = jax.jit(f)
        np.testing.assert_array_equal(g(x, w), jnp.sin(x) * 3)
        assert "conditional(" in g.lower(x, w).compile().as_text()
        assert np.all(np.isnan(g(x, jnp.asarray([0, -1, 2]))))  # one broken member poisons the batch: never silent


@pytest.mark.parametrize("compact", [True, False])
def test_runner_with_rebuilds_between_steps_equals_the_scanned_step(compact):
    """jd.run takes the list decision between steps (nested while loops); rollout keeps it inside the step
    (a lax.cond): the same steps, rebuilds, histories and trajectory (to rounding), moving lid included."""
    from jaxdem import simulate

    system, state = _scene(3, lid_speed=0.5)
    sim = _pair(system, state, compact)
    ref = np.asarray(sim.neighbours.reference_position)
    a, _ = jd.run(system, sim, 600, record_every=200)
    b = jax.jit(lambda s: simulate.rollout(system, s, 600))(sim)
    assert not np.array_equal(ref, np.asarray(a.neighbours.reference_position)), "the list was never rebuilt"
    assert int(a.step) == int(b.step) == 600 and int(a.error) == int(b.error) == 0
    # rebuilt at the same steps: a step apart the reference positions would differ by v dt ~ 5e-8 m, not by the
    # programs' rounding (XLA may fuse the two loops differently: 1.7e-18 m, one ulp, with its LLVM-IR emitters)
    np.testing.assert_allclose(a.neighbours.reference_position, b.neighbours.reference_position, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.neighbours.idx, b.neighbours.idx)
    np.testing.assert_allclose(a.state.position, b.state.position, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.history, b.history, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.wall_history, b.wall_history, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.state.force, b.state.force, rtol=0, atol=1e-9 * float(np.abs(b.state.force).max()))


def test_requested_table_sizes_are_used_below_the_floors_and_outgrown_by_the_usual_rule():
    """A scene's own table sizes replace the heuristic floors while they hold today's pairs (plus the extra a
    reallocation asks for); past them an allocation takes the usual rule, so an overflow still grows the table
    (the runner's recovery itself: test_table_overflow_is_recovered_without_losing_steps)."""
    system, state = _scene(3, n=100, seed=5)
    default = _pair(system, state, True)
    listed = int(np.sum(np.asarray(default.neighbours.pairs.slot) < default.neighbours.idx.size))
    near = int(np.sum(np.asarray(default.neighbours.walls.particle) < state.count))
    sized = _pair(system, state, True, pair_capacity=listed + 1, wall_capacity=near + 1)
    assert sized.neighbours.pairs.capacity == listed + 1 < default.neighbours.pairs.capacity
    assert sized.neighbours.walls.capacity == near + 1 < default.neighbours.walls.capacity
    np.testing.assert_array_equal(np.asarray(sized.neighbours.pairs.slot)[:listed], np.asarray(default.neighbours.pairs.slot)[:listed])
    # what the runner asks for after an overflow (neighbours.grown_capacity): the full capacity more
    grown = simulate.reallocate(sized, 0, sized.neighbours.pairs.capacity, sized.neighbours.walls.capacity)
    roomy = simulate.reallocate(default, 0, sized.neighbours.pairs.capacity, sized.neighbours.walls.capacity)
    assert grown.neighbours.pairs.capacity == roomy.neighbours.pairs.capacity > listed + 1
    assert grown.neighbours.walls.capacity == roomy.neighbours.walls.capacity > near + 1
    wider = _pair(system, state, True, pair_capacity=10 * listed)  # a size above today's need is used as it is
    assert wider.neighbours.pairs.capacity == min(10 * listed, state.count * wider.neighbours.idx.shape[1] // 2)
    for bad in (dict(pair_capacity=0), dict(wall_capacity=2.5), dict(row_capacity=-3)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            jd.NeighbourSearch.for_particles(state.position, state.radius, **bad)


def test_a_table_of_several_blocks_gives_the_run_and_the_gradient_of_one_evaluation(graded_rollout, monkeypatch):
    """A pair table of at least ``forces.PAIR_BLOCKS_FROM`` pairs is evaluated block by block (a ``lax.scan`` that
    carries the force and torque sums, padded to whole blocks, the blocks of padding only skipped): the same
    trajectory, per-pair history and gradient as one evaluation of the whole table."""
    system, _, sim, whole, g_whole = graded_rollout
    capacity = sim.neighbours.pairs.capacity
    block = max(capacity // 12, 1)
    monkeypatch.setattr(forces, "PAIR_BLOCK", block)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)
    assert "scan" in str(jax.make_jaxpr(lambda h: forces._pairs_in_blocks(system, sim.state, sim.neighbours.idx, sim.neighbours.pairs.slot,
                                                                          h, system.dt))(sim.history))
    listed = int(np.sum(np.asarray(whole.neighbours.pairs.slot) < whole.neighbours.idx.size))
    # what the case covers: the last block padded, several blocks carrying the sums, and blocks of padding only
    assert capacity % block != 0 and -(-listed // block) >= 3
    assert -(-capacity // block) * block - listed >= block, "no block of padding only: the test tests nothing"
    # an accelerator evaluates the same table whole (no core cache to fit; each block would be a device-loop iteration)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert "scan" not in str(jax.make_jaxpr(lambda h: forces._pairs_in_blocks(system, sim.state, sim.neighbours.idx, sim.neighbours.pairs.slot,
                                                                              h, system.dt))(sim.history))
    monkeypatch.undo()
    monkeypatch.setattr(forces, "PAIR_BLOCK", block)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)
    (_, blocked), g_blocked = _young_loss(system, sim)(jnp.log(system.materials.young))
    np.testing.assert_allclose(blocked.state.position, whole.state.position, rtol=0, atol=1e-15)
    np.testing.assert_allclose(blocked.history, whole.history, rtol=0, atol=1e-18)
    np.testing.assert_allclose(g_blocked, g_whole, rtol=1e-10, atol=1e-14 * float(np.abs(g_whole).max()))


def test_a_near_part_reorders_a_blocked_table_and_changes_nothing_else(graded_rollout, monkeypatch):
    """A pair table evaluated in blocks gets a near part (neighbours.near_first: the listed pairs that can touch
    first, the blocks past them skipped until some particle has moved NEAR_SKIN x skin / 2). Through the runner
    (orderings and rebuilds between steps) and through a rollout and its gradient: the same trajectory, per-slot
    history and energy ledger as the same blocked table without one, blocks skipped; a rollout's trajectory, history
    and gradient as the whole table's (the module's reference)."""
    system, state = _scene(3, n=80, seed=4, lid_speed=0.5)
    system = system.replace(track_energy=True)
    capacity = _pair(system, state, True).neighbours.pairs.capacity
    block = max(capacity // 16, 1)
    monkeypatch.setattr(forces, "PAIR_BLOCK", block)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)
    near = _pair(system, state, True)
    monkeypatch.setattr(nl, "NEAR_SKIN", None)
    plain = _pair(system, state, True)
    monkeypatch.undo()
    monkeypatch.setattr(forces, "PAIR_BLOCK", block)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)
    table = near.neighbours.pairs
    assert table.near is not None and plain.neighbours.pairs.near is None
    assert int(table.near) == table.capacity and not np.isfinite(np.asarray(table.near_reference)).any()  # not ordered yet

    # an ordering moves pairs, not contacts: near pairs first, the same set of slots, the same per-slot history
    ran, _ = jd.run(system, near, 200)
    before = ran.neighbours.pairs
    ordered, history = nl.near_first(before, ran.neighbours.idx, ran.state.position + 1e-6, ran.state.radius, ran.history)
    k = ran.neighbours.idx.shape[1]
    listed = np.asarray(ordered.slot) < ran.neighbours.idx.size
    m = int(ordered.near)
    assert listed[:m].all() and 0 < m < listed.sum() - block, "no block past the near part: the test tests nothing"
    np.testing.assert_array_equal(np.sort(np.asarray(ordered.slot)), np.sort(np.asarray(before.slot)))
    s = np.asarray(ordered.slot)[:listed.sum()]
    i, j = s // k, np.asarray(ran.neighbours.idx).reshape(-1)[s]
    x, r = np.asarray(ran.state.position) + 1e-6, np.asarray(ran.state.radius)
    gap = np.linalg.norm(x[j] - x[i], axis=1) - r[i] - r[j]
    assert (gap[:m] < float(ordered.near_skin)).all() and (gap[m:] >= float(ordered.near_skin) * (1 - 1e-12)).all()
    assert np.abs(np.asarray(ran.history)).max() > 0
    np.testing.assert_array_equal(nl.slot_history(ordered, history), nl.slot_history(before, ran.history))

    # the runner: orderings between steps, rebuilds, the ledger
    a, b = near, plain
    orderings, skipped = 0, False
    for _ in range(6):  # 200-step chunks: the chunk compiled above
        reference = np.asarray(a.neighbours.pairs.near_reference)
        a, _ = jd.run(system, a, 200)
        b, _ = jd.run(system, b, 200)
        orderings += not np.array_equal(reference, np.asarray(a.neighbours.pairs.near_reference))
        listed = int(np.sum(np.asarray(a.neighbours.pairs.slot) < a.neighbours.idx.size))
        skipped |= -(-int(a.neighbours.pairs.near) // block) < -(-listed // block)
    assert orderings >= 3 and skipped
    np.testing.assert_allclose(a.state.position, b.state.position, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.state.force, b.state.force, rtol=0, atol=1e-9 * float(np.abs(b.state.force).max()))
    np.testing.assert_allclose(jd.slot_history(a), jd.slot_history(b), rtol=0, atol=1e-9 * float(np.abs(b.history).max()))
    for (path, got), want in zip(jax.tree_util.tree_leaves_with_path(a.ledger), jax.tree.leaves(b.ledger)):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * max(float(np.abs(want).max()), 1e-30), err_msg=str(path))

    # a rollout (the ordering inside the step) and its gradient, against the module's whole-table reference
    system, _, sim, whole, g_whole = graded_rollout
    block = max(sim.neighbours.pairs.capacity // 12, 1)
    monkeypatch.setattr(forces, "PAIR_BLOCK", block)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)
    near = jd.init(system, sim.state, sim.search, check=False)
    assert near.neighbours.pairs.near is not None
    (_, end), g_near = _young_loss(system, near)(jnp.log(system.materials.young))
    assert np.isfinite(np.asarray(end.neighbours.pairs.near_reference)).all()  # ordered in the rollout
    np.testing.assert_allclose(end.state.position, whole.state.position, rtol=0, atol=1e-15)
    np.testing.assert_allclose(jd.slot_history(end), jd.slot_history(whole), rtol=0, atol=1e-18)
    np.testing.assert_allclose(g_near, g_whole, rtol=1e-10, atol=1e-14 * float(np.abs(g_whole).max()))


def test_the_running_count_of_an_ordering_is_the_cumsum():
    """neighbours._inclusive_count (rows of 512, then their totals) equals the cumsum, on whole rows and not."""
    rng = np.random.default_rng(0)
    for n in (131072, 3 * 512, 1000, 7):
        flags = rng.random(n) < 0.6
        np.testing.assert_array_equal(nl._inclusive_count(jnp.asarray(flags)), np.cumsum(flags))


def test_a_near_part_only_where_it_is_read_kept_through_reallocations_and_reset_by_new_radii(monkeypatch):
    """A model evaluated per slot (a rolling law: (N, K, H) history) gets no near part and runs; a reallocated list
    has a near part exactly when the list it replaces had one (the run's pytree keeps its structure: checkpoints
    and a resumed run's template are made from the first); new radii mark the list for a rebuild (its wall table's
    and near part's gaps were measured with the old ones) and the near part not ordered."""
    system, state = _scene(3, n=80, seed=4, lid_speed=0.5)
    capacity = _pair(system, state, True).neighbours.pairs.capacity
    block = max(capacity // 16, 1)
    monkeypatch.setattr(forces, "PAIR_BLOCK", block)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)
    rolling = system.replace(model=jd.ContactModel(jd.Hertz(), jd.Mindlin(), jd.RollingSpring(friction=jnp.asarray(0.1),
                                                                                            stiffness_ratio=jnp.asarray(0.5))))
    sim = _pair(rolling, state, True)
    assert sim.history.ndim == 3 and sim.neighbours.pairs.near is None
    ran, _ = jd.run(rolling, sim, 20)  # traced near_first on the per-slot history before
    assert np.isfinite(np.asarray(ran.state.position)).all() and ran.neighbours.pairs.near is None

    near = _pair(system, state, True)
    assert near.neighbours.pairs.near is not None
    grown = simulate.reallocate(near, 0, extra_pairs=capacity)
    assert grown.neighbours.pairs.capacity > capacity and grown.neighbours.pairs.near is not None
    assert jax.tree.structure(grown) == jax.tree.structure(near)
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 10 * capacity)  # a whole table now: allocated without a near part
    small = _pair(system, state, True)
    assert small.neighbours.pairs.near is None
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * block)  # the reallocation would now give it one
    grown = simulate.reallocate(small, 0, extra_pairs=capacity)
    assert grown.neighbours.pairs.near is None and jax.tree.structure(grown) == jax.tree.structure(small)

    # radii that grow close the gaps the wall table and the ordering measured: a compaction's radius step marks the
    # list for a rebuild at the next step (which orders the near part again) and the near part not ordered
    from jaxdem.specimen import compact
    ordered, _ = nl.near_first(near.neighbours.pairs, near.neighbours.idx, near.state.position, near.state.radius, near.history)
    assert int(ordered.near) < ordered.capacity
    sim = compact._with_radii(near.replace(neighbours=near.neighbours.replace(pairs=ordered)), compact._scaled(near.state, 1.01))
    assert int(sim.neighbours.pairs.near) == ordered.capacity and np.isinf(np.asarray(sim.neighbours.pairs.near_reference)).all()
    np.testing.assert_array_equal(sim.neighbours.pairs.moved_to, ordered.moved_to)
    np.testing.assert_allclose(sim.state.radius, 1.01 * near.state.radius, rtol=1e-15)
    assert bool(nl.needs_rebuild(sim.neighbours, sim.state.position, sim.state.walls, sim.state.radius))
    assert not bool(nl.needs_rebuild(near.neighbours, near.state.position, near.state.walls, near.state.radius))
    stepped = simulate.step(system, sim)
    assert np.isfinite(np.asarray(stepped.neighbours.reference_position)).all()  # rebuilt at the new radii
    assert int(stepped.neighbours.pairs.near) < stepped.neighbours.pairs.capacity  # and ordered


def test_a_checkpoint_restores_with_the_near_part_it_was_written_with(monkeypatch):
    """io.restore takes the near part from the checkpoint (whether a table gets one depends on the backend that
    allocated it): an ordered table with one into a template without, and one without into a template with."""
    from jaxdem import io

    system, state = _scene(3, n=80, seed=4, lid_speed=0.5)
    capacity = _pair(system, state, True).neighbours.pairs.capacity
    monkeypatch.setattr(forces, "PAIR_BLOCK", max(capacity // 16, 1))
    monkeypatch.setattr(forces, "PAIR_BLOCKS_FROM", 2 * max(capacity // 16, 1))
    near = _pair(system, state, True)
    nbrs, history = nl.order_near(near.neighbours, near.state.position + 1e-6, near.state.radius, near.history)
    near = near.replace(neighbours=nbrs, history=history)
    assert int(near.neighbours.pairs.near) < capacity and not np.array_equal(near.neighbours.pairs.moved_to, np.arange(capacity))
    monkeypatch.setattr(nl, "NEAR_SKIN", None)
    plain = _pair(system, state, True)
    assert plain.neighbours.pairs.near is None
    for written, template in ((near, plain), (plain, near)):
        restored = io.restore(template, io._leaves(written), io._static(written))
        assert jax.tree.structure(restored) == jax.tree.structure(written)
        for (key, a), b in zip(jax.tree_util.tree_leaves_with_path(restored), jax.tree.leaves(written)):
            np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(key))
