"""Contact forces against oracles: Newton's third law, -dU/d(delta), all-pairs, rebuilds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import forces, neighbours as nl
from jaxdem.contact.geometry import Contact
from jaxdem.materials import PairMaterial
from helpers import random_cluster

MODELS = {
    "hertz-mindlin": jd.ContactModel(jd.Hertz(), jd.Mindlin()),
    "linear-coulomb": jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(2.0e4)), jd.LinearCoulomb(damped=True)),
    "hertz": jd.ContactModel(jd.Hertz()),
}


def _cluster(dim, n=60, polydispersity=1.0, model="hertz-mindlin", seed=0, walls=False):
    x, r, side = random_cluster(n, dim, key=seed, polydispersity=polydispersity, packing=0.5 if dim == 2 else 0.35)
    mats = jd.Materials.create([5e6, 2e7], [0.3, 0.25], [2500.0, 2000.0], friction=[0.5, 0.3], restitution=[0.5, 0.8])
    rng = np.random.default_rng(seed + 1)
    planes = jd.box_walls(np.zeros(dim), np.full(dim, side)) if walls else None
    state = jd.State.create(
        x, r, mats, material=rng.integers(0, 2, n), velocity=rng.normal(0, 0.05, (n, dim)),
        angular_velocity=rng.normal(0, 20.0, (n, 1 if dim == 2 else 3)), walls=planes,
    )
    system = jd.System(MODELS[model], mats, jnp.asarray(1e-6), jnp.asarray(np.eye(dim)[-1] * -9.81), track_energy=True)
    return system, state


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("model", list(MODELS))
def test_newtons_third_law_per_contact(dim, model):
    system, state = _cluster(dim, model=model)
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)
    sim, _ = jd.run(system, sim, 20)  # build up tangential history
    pc = forces.particle_contacts(system, sim.state, sim.neighbours.idx, sim.history, 0.0)
    f = np.asarray(pc.force)
    idx = np.asarray(sim.neighbours.idx)
    n = state.count
    f_ij = f[np.arange(n)[:, None], idx.clip(0, n - 1) * 0 + np.arange(idx.shape[1])]
    # slot of i in row j: AllPairs rows skip the diagonal
    i, k = np.nonzero(np.abs(f).sum(-1) > 0)
    j = idx[i, k]
    k_back = i - (i > j)
    assert len(i) > 20
    np.testing.assert_allclose(f[i, k], -f[j, k_back], rtol=1e-9, atol=1e-12 * np.abs(f).max())
    del f_ij
    # torques: equal and opposite contact force at the contact point
    if system.model.needs_rotation:
        tau = np.asarray(pc.torque)
        assert np.abs(tau).max() > 0


@pytest.mark.parametrize("law", [jd.Hertz(), jd.LinearSpringDashpot(stiffness=jnp.asarray(3.0e5))])
def test_elastic_force_is_minus_gradient_of_energy(law):
    mat = PairMaterial(jnp.asarray(2.7e6), jnp.asarray(1.0e6), jnp.asarray(0.5), jnp.asarray(1.0))

    def contact(delta):
        return Contact(jnp.array([1.0, 0, 0]), delta, jnp.zeros(3), 1e-3 - delta / 2, jnp.asarray(5e-4), jnp.asarray(5e-6), delta > 0)

    for delta in [1e-7, 3e-6, 4e-5]:
        d = jnp.asarray(delta)
        force = law(contact(d), mat).elastic
        grad = jax.grad(lambda x: law(contact(x), mat).energy)(d)
        np.testing.assert_allclose(force, grad, rtol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_neighbour_list_forces_equal_all_pairs(dim):
    system, state = _cluster(dim, n=200, polydispersity=5.0, walls=True)
    brute = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)
    cells = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius), check=False)
    assert cells.neighbours.idx.shape[1] < brute.neighbours.idx.shape[1]
    np.testing.assert_allclose(cells.state.force, brute.state.force, rtol=1e-10, atol=1e-12 * float(np.abs(brute.state.force).max()))
    np.testing.assert_allclose(cells.state.torque, brute.state.torque, rtol=1e-10, atol=1e-12 * float(np.abs(brute.state.torque).max()))


def _contact_set(sim):
    """{(i, j): history} of the contacts that currently overlap."""
    idx = np.asarray(sim.neighbours.idx)
    h = np.asarray(jd.slot_history(sim))
    n = idx.shape[0]
    out = {}
    for i, k in zip(*np.nonzero(np.abs(h).sum(-1) > 0)):
        if idx[i, k] < n:
            out[(i, int(idx[i, k]))] = h[i, k]
    return out


@pytest.mark.parametrize("dim", [2, 3])
def test_frequent_rebuilds_match_brute_force(dim):
    """A tiny skin forces rebuilds every few steps; forces and history stay those of all-pairs."""
    system, state = _cluster(dim, n=80, polydispersity=2.0, walls=True, seed=3)
    system = system.replace(dt=jnp.asarray(2e-6))
    state = state.replace(velocity=state.velocity * 5)  # ~0.25 m/s: particles move 5e-7 m a step
    brute = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, skin=1e-5, capacity_multiplier=3.0)
    listed = jd.init(system, state, search, check=False)
    ref0 = np.asarray(listed.neighbours.reference_position)
    brute, _ = jd.run(system, brute, 200)
    listed, _ = jd.run(system, listed, 200)
    assert not np.array_equal(ref0, np.asarray(listed.neighbours.reference_position)), "the list was never rebuilt"
    np.testing.assert_allclose(listed.state.position, brute.state.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(listed.state.force, brute.state.force, rtol=1e-7, atol=1e-9 * float(np.abs(brute.state.force).max()))
    a, b = _contact_set(listed), _contact_set(brute)
    assert a.keys() == b.keys() and len(a) > 10
    for key in a:
        np.testing.assert_allclose(a[key], b[key], rtol=1e-7, atol=1e-15)


def test_a_packing_carried_as_a_whole_keeps_its_list_and_its_forces(dim=3):
    """The rebuild test allows for a common translation (neighbours.needs_rebuild): a packing carried at 30 m/s
    moves ten skins without a rebuild and keeps the forces and history of all-pairs (a collapsing one still
    rebuilds: test_frequent_rebuilds_match_brute_force)."""
    system, state = _cluster(dim, n=80, polydispersity=2.0, seed=3)
    system = system.replace(gravity=jnp.zeros(dim))
    state = state.replace(velocity=state.velocity + 30.0 * jnp.asarray(np.eye(dim)[0]))
    brute = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, skin=4e-4)
    listed = jd.init(system, state, search, check=False)
    ref0 = np.asarray(listed.neighbours.reference_position)
    brute, _ = jd.run(system, brute, 150)  # while most contacts of the released cluster still hold
    listed, _ = jd.run(system, listed, 150)
    moved = float(np.linalg.norm(np.asarray(listed.state.position) - ref0, axis=1).min())
    assert moved > 10 * search.skin, moved  # every particle moved ten skins ...
    np.testing.assert_array_equal(ref0, np.asarray(listed.neighbours.reference_position))  # ... with the build's list
    np.testing.assert_allclose(listed.state.position, brute.state.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(listed.state.force, brute.state.force, rtol=1e-7, atol=1e-9 * float(np.abs(brute.state.force).max()))
    a, b = _contact_set(listed), _contact_set(brute)
    assert a.keys() == b.keys() and len(a) > 10, len(a)
    for key in a:
        np.testing.assert_allclose(a[key], b[key], rtol=1e-7, atol=1e-15)


def test_overflow_is_recovered_without_losing_steps():
    """Start with a list too short for what comes; the runner reallocates and re-runs chunks."""
    system, state = _cluster(3, n=100, walls=False, seed=5)
    system = system.replace(dt=jnp.asarray(2e-6))
    # spread-out start, then a strong pull to the centre compacts the cluster
    centre = state.position.mean(0)
    state = state.replace(position=centre + 1.15 * (state.position - centre), velocity=-(state.position - centre) * 100.0)
    roomy = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, capacity_multiplier=4.0), check=False)
    tight = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, capacity_multiplier=1.0), check=False)
    k0 = tight.neighbours.idx.shape[1]
    roomy, ta = jd.run(system, roomy, 1000, record_every=250, record=("position",))
    tight, tb = jd.run(system, tight, 1000, record_every=250, record=("position",))
    assert tight.neighbours.idx.shape[1] > k0, "no overflow happened: the test does not test anything"
    assert not roomy.neighbours.did_buffer_overflow
    np.testing.assert_array_equal(ta.step, tb.step)
    np.testing.assert_allclose(tb["position"], ta["position"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tight.state.force, roomy.state.force, rtol=1e-8, atol=1e-9 * float(np.abs(roomy.state.force).max()))


def test_full_grid_cells_are_grown_and_the_run_recovers(monkeypatch):
    """Cells sized for the spread-out start (today's occupancy alone, the dense-packing floor switched off) fill
    as the cluster compacts; the runner gives the cells more places and re-runs the chunk (growing the rows
    alone gave the same cells back and reallocated forever), with the trajectory of a roomy list."""
    system, state = _cluster(3, n=100, walls=False, seed=5)
    system = system.replace(dt=jnp.asarray(2e-6))
    centre = state.position.mean(0)
    state = state.replace(position=centre + 1.15 * (state.position - centre), velocity=-(state.position - centre) * 100.0)
    roomy = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, capacity_multiplier=4.0), check=False)
    monkeypatch.setattr(nl, "_DENSEST", {2: 1e-6, 3: 1e-6})
    tight = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, capacity_multiplier=1.0), check=False)
    c0 = tight.neighbours.cell_capacity
    grown = []
    spy = nl.grown_capacity
    monkeypatch.setattr(nl, "grown_capacity", lambda nbrs, *a: grown.append(bool(nbrs.cell_full)) or spy(nbrs, *a))
    roomy, ta = jd.run(system, roomy, 1000, record_every=250, record=("position",))
    tight, tb = jd.run(system, tight, 1000, record_every=250, record=("position",))
    assert any(grown) and tight.neighbours.cell_capacity > c0, "no grid cell filled: the test does not test anything"
    np.testing.assert_array_equal(ta.step, tb.step)
    np.testing.assert_allclose(tb["position"], ta["position"], rtol=0, atol=1e-12)


def test_a_list_that_keeps_overflowing_stops_the_run_with_a_message(monkeypatch):
    """Should a reallocation not cure an overflow, the runner stops after MAX_REALLOCATIONS re-runs of the chunk
    with the sizes it reached, instead of reallocating forever."""
    from jaxdem import simulate

    system, state = _cluster(3, n=60, walls=False, seed=5)
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius), check=False)
    monkeypatch.setattr(simulate, "MAX_REALLOCATIONS", 2)
    monkeypatch.setattr(simulate, "reallocate", lambda sim, *a: sim)  # a reallocation that cures nothing
    flagged = sim.replace(neighbours=sim.neighbours.replace(full=jnp.array(True)))  # a row full at every re-run
    with pytest.raises(RuntimeError, match="still overflowed after 2 reallocations in the chunk from step 0"):
        jd.run(system, flagged, 20)


def test_remap_history_follows_the_pair():
    n = 4  # padding index
    old = jnp.array([[1, 2, n], [0, n, n], [0, 3, n], [2, n, n]])
    hist = jnp.arange(4 * 3 * 2, dtype=float).reshape(4, 3, 2) + 1
    new = jnp.array([[2, 3, 1, n], [n, 0, n, n], [3, n, n, n], [n, n, n, n]])
    out = np.asarray(nl.remap_history(old, new, hist))
    np.testing.assert_array_equal(out[0, 0], hist[0, 1])  # pair (0, 2) moved slot
    np.testing.assert_array_equal(out[0, 1], 0)  # (0, 3) is new: no history
    np.testing.assert_array_equal(out[0, 2], hist[0, 0])  # (0, 1)
    np.testing.assert_array_equal(out[0, 3], 0)  # padding
    np.testing.assert_array_equal(out[1, 1], hist[1, 0])  # (1, 0)
    np.testing.assert_array_equal(out[1, [0, 2, 3]], 0)
    np.testing.assert_array_equal(out[2, 0], hist[2, 1])  # (2, 3); (2, 0) dropped
    np.testing.assert_array_equal(out[3], 0)  # (3, 2) dropped, all padding


@pytest.mark.parametrize("dim,gyration,thickness", [(3, 2 / 5, None), (2, 2 / 5, None), (2, 1 / 2, 1e-3)])
def test_sliding_sphere_ends_rolling(dim, gyration, thickness):
    """A sphere (disk) launched sliding without spin on a plane ends rolling at
    v0 / (1 + I / (m a^2)) -- 5/7 (2/3) of v0 when the arm a = R - delta is R.

    Coulomb friction decelerates it and spins it up until v = w a; the final speed
    is independent of mu and of the tangential stiffness (rigid-body mechanics).
    """
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=0.4, restitution=0.5)
    r = 1e-3
    x = np.zeros((1, dim))
    v = np.zeros((1, dim))
    v[0, 0] = 0.5
    walls = jd.Planes.create(np.zeros(dim), np.eye(dim)[-1])
    g = np.zeros(dim)
    g[-1] = -9.81
    state = jd.State.create(x, r, mats, velocity=v, walls=walls, thickness=thickness)
    # resting overlap under gravity
    m = float(state.mass[0])
    e_star = 1e7 / (2 * (1 - 0.3**2))
    delta = (m * 9.81 / (4 / 3 * e_star * np.sqrt(r))) ** (2 / 3)
    state = state.replace(position=state.position.at[0, -1].set(r - delta))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(2e-6), jnp.asarray(g))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True))
    sim, _ = jd.run(system, sim, 40_000)  # sliding lasts 2 v0 / (7 mu g) = 0.036 s in 3D
    vx = float(sim.state.velocity[0, 0])
    spin = float(sim.state.angular_velocity[0, 1 if dim == 3 else 0])
    arm = r - delta
    ratio = 1.0 / (1.0 + gyration * r**2 / arm**2)
    assert abs(vx / 0.5 - ratio) < 2e-3
    # rolling without slip: the contact point (at -a e_z, a = R - delta) is at rest,
    # v + w x (-a e_z) = 0  ->  v_x = a w_y (3D), v_x = -a w (2D, w about the out-of-plane axis)
    rolling = spin * arm if dim == 3 else -spin * arm
    assert abs(rolling / vx - 1) < 1e-3


def test_moving_wall_and_applied_force_do_the_boundary_work():
    """An elastic wall moving at u hits a sphere at rest: it leaves at 2u (wall frame:
    v -> -v); the kinetic energy gained equals the wall's work in the ledger. A
    constant applied force accelerates a free particle exactly (Verlet is exact
    for constant forces) and its work is booked as boundary work too."""
    mats = jd.Materials.create(1e7, 0.3, 2500.0, restitution=1.0)
    r, u = 1e-3, 0.1
    wall = jd.Planes.create([0.0, 0.0, -1e-5], [0.0, 0.0, 1.0], velocity=[0.0, 0.0, u])
    applied = jnp.array([[1e-6, 0.0, 0.0]])
    state = jd.State.create([[0.0, 0.0, r]], r, mats, walls=wall)
    system = jd.System(jd.ContactModel(jd.Hertz()), mats, jnp.asarray(1e-7), applied_force=applied, track_energy=True)
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True))
    n = 20_000
    sim, traj = jd.run(system, sim, n, record_every=n // 4, record=("energy", "wall_position"))
    v = np.asarray(sim.state.velocity[0])
    m = float(state.mass[0])
    t = n * 1e-7
    np.testing.assert_allclose(v[2], 2 * u, rtol=1e-5)
    np.testing.assert_allclose(v[0], 1e-6 / m * t, rtol=1e-10)
    np.testing.assert_allclose(traj["wall_position"][-1, 0, 2], -1e-5 + u * t, rtol=1e-12)
    e = {k: traj[k][-1] for k in traj.fields}
    np.testing.assert_allclose(e["energy_boundary_work"], 0.5 * m * np.sum(v**2), rtol=1e-5)
    # the balance: stored + dissipated - boundary work = initial total (zero)
    assert abs(e["energy_total"]) < 1e-5 * e["energy_kinetic_translational"]


def test_history_is_dropped_when_the_contact_opens():
    from helpers import two_sphere_impact

    system, state, search, ref = two_sphere_impact(0.2, restitution=0.7, dt_fraction=0.01, tangential=jd.Mindlin(), friction=0.3)
    state = state.replace(velocity=state.velocity.at[0, 1].set(0.1))  # oblique: tangential motion at the contact
    sim = jd.init(system, state, search)
    during, _ = jd.run(system, sim, 50)
    assert float(jnp.abs(during.history).max()) > 0
    after, _ = jd.run(system, during, 100)
    assert float(after.state.position[1, 0] - after.state.position[0, 0]) > 2 * 0.01  # separated
    assert float(jnp.abs(after.history).max()) == 0.0
