"""Periodic and deforming cells: affine motion, contacts across faces, history through a wrap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxdem as jd
from jaxdem.cell import Cell

MATS = {"young": 5e6, "poisson": 0.3, "density": 2500.0, "friction": 0.5, "restitution": 0.5}
R = 1e-3
#: one compiled rollout per scene shape (system and state are arguments, not closure constants)
ROLL = jax.jit(jd.rollout, static_argnums=2)


def _scene(x, v, w, cell, dt=2e-7, radius=R, brute_force=False, capacity_multiplier=1.25):
    mats = jd.Materials.create(**MATS)
    state = jd.State.create(x, radius, mats, velocity=v, angular_velocity=w, cell=cell)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(dt))
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=brute_force, cell=cell, capacity_multiplier=capacity_multiplier)
    return system, jd.init(system, state, search, check=False)


def test_cell_without_contacts_moves_particles_exactly_affinely():
    rng = np.random.default_rng(0)
    box = np.array([[0.02, 0.003, -0.002], [0.0, 0.025, 0.004], [0.0, 0.0, 0.03]])
    lg = np.array([[-2.0, 5.0, 1.0], [0.0, 1.5, -3.0], [0.0, 0.0, 0.5]])
    s0 = rng.random((20, 3))
    x0 = s0 @ box.T
    # tiny particles: no contacts at all
    system, sim = _scene(x0, np.zeros((20, 3)), np.zeros((20, 3)), Cell.create(box, lg), dt=1e-5, radius=1e-5, brute_force=True)
    n = 400
    sim = ROLL(system, sim, n)
    h = scipy.linalg.expm(n * 1e-5 * lg) @ box
    np.testing.assert_allclose(sim.state.cell.shape, h, rtol=1e-12, atol=1e-15)
    s = np.asarray(sim.state.position) @ np.linalg.inv(h).T
    ds = s - s0
    np.testing.assert_allclose(ds - np.round(ds), 0.0, atol=1e-12)
    assert np.all((s > -1e-12) & (s < 1 + 1e-12))  # wrapped into the cell
    np.testing.assert_array_equal(sim.state.velocity, 0.0)


def test_fluctuating_velocity_is_relative_to_the_homogeneous_flow():
    """A lone particle with v' in a cell in simple shear u_x = 10 z follows dx/dt = L x + v'
    (discrete: x_{k+1} = exp(dt L)(x_k + dt v'), here exp(dt L) = I + dt L)."""
    box = np.diag([0.02, 0.02, 0.02])
    lg = np.zeros((3, 3))
    lg[0, 2] = 10.0
    v = np.array([[0.0, 0.0, 0.01]])
    dt, n, z0 = 1e-4, 100, 0.005
    system, sim = _scene(np.array([[0.01, 0.01, z0]]), v, np.zeros((1, 3)), Cell.create(box, lg), dt=dt, brute_force=True)
    sim = ROLL(system, sim, n)
    x = np.asarray(sim.state.position)[0]
    assert x[2] == pytest.approx(z0 + 0.01 * n * dt, rel=1e-12, abs=0.0)
    assert x[0] == pytest.approx(0.01 + 10 * dt * (n * z0 + 0.01 * dt * n * (n + 1) / 2), rel=1e-12, abs=0.0)
    assert x[1] == pytest.approx(0.01, rel=1e-12, abs=0.0)
    np.testing.assert_allclose(sim.state.velocity, v, rtol=0, atol=0)  # no force: v' is constant


def _pair(offset):
    """Two overlapping spheres approaching obliquely with spins, shifted by ``offset``."""
    x = np.array([[0.0, 0.0, 0.0], [1.95 * R, 0.3 * R, -0.2 * R]]) + offset
    v = np.array([[0.0, 0.0, 0.0], [-0.3, -0.1, 0.05]])
    w = np.array([[10.0, -40.0, 20.0], [-30.0, 5.0, 15.0]])
    return x, v, w


@pytest.mark.parametrize("brute_force", [True, False])
def test_contact_across_the_boundary_equals_the_interior_contact(brute_force):
    """Same pair inside the cell and straddling two faces (the sheared one included), in a cell
    that shears and stretches; the pair drifts so that a particle wraps during the run, while the
    tangential spring is loaded: forces, torques and history must not notice."""
    box = np.diag([12 * R, 12 * R, 12 * R])
    lg = np.zeros((3, 3))
    lg[0, 2], lg[1, 1], lg[2, 2] = 30.0, 5.0, -5.0
    cell = Cell.create(box, lg)
    drift = np.array([-2.0, 0.0, -1.5])  # common fluctuating velocity: particle 0 crosses the x and z faces
    runs = {}
    for name, offset in {"interior": np.array([5 * R, 5 * R, 5 * R]), "across": np.array([0.03 * R, 5 * R, 0.03 * R])}.items():
        x, v, w = _pair(offset)
        system, sim = _scene(x, v + drift, w, cell, brute_force=brute_force)
        forces, wraps, last = [], 0, np.asarray(sim.state.position)
        for _ in range(6):
            sim = ROLL(system, sim, 25)
            forces.append(np.asarray(sim.state.force))
            now = np.asarray(sim.state.position)
            wraps += int(np.sum(np.abs(now - last) > 5 * R))
            last = now
        runs[name] = (np.array(forces), sim, wraps)
    f_in, sim_in, wraps_in = runs["interior"]
    f_out, sim_out, wraps_out = runs["across"]
    assert wraps_in == 0 and wraps_out == 2  # particle 0 wrapped in x and in z during the run
    assert np.all(np.linalg.norm(f_in, axis=-1) > 0.01)  # stayed in contact, loaded
    np.testing.assert_allclose(f_out, f_in, rtol=1e-9, atol=1e-9 * np.abs(f_in).max())
    np.testing.assert_allclose(sim_out.state.torque, sim_in.state.torque, rtol=1e-9, atol=1e-12)
    h_in = np.asarray(jd.slot_history(sim_in))[np.asarray(sim_in.neighbours.idx) == 1]
    h_out = np.asarray(jd.slot_history(sim_out))[np.asarray(sim_out.neighbours.idx) == 1]
    assert np.abs(h_in).max() > 1e-7  # the tangential spring is loaded ...
    np.testing.assert_allclose(h_out, h_in, rtol=1e-9, atol=1e-15)  # ... and survived the wrap


def test_affine_velocity_enters_the_contact_across_the_sheared_face():
    """Two particles at rest in the flow, touching across the z faces of a cell in simple shear:
    the relative contact velocity is the shear rate times the branch vector's z component."""
    from jaxdem.forces import particle_pairs

    box = np.diag([10 * R, 10 * R, 10 * R])
    lg = np.zeros((3, 3))
    lg[0, 2] = 50.0
    x = np.array([[5 * R, 5 * R, 0.5 * R], [5 * R, 5 * R, 10 * R - 1.45 * R]])
    system, sim = _scene(x, np.zeros((2, 3)), np.zeros((2, 3)), Cell.create(box, lg), brute_force=True)
    c, _ = particle_pairs(system, sim.state, sim.neighbours.idx)
    np.testing.assert_allclose(c.normal[0, 0], [0, 0, -1], atol=1e-12)
    assert bool(c.active[0, 0])
    # i = particle 0 sees j below it (branch -1.95 R along z): v_i - v_j = -L d = +50 * 1.95 R along x
    np.testing.assert_allclose(c.velocity[0, 0], [50.0 * 1.95 * R, 0, 0], rtol=1e-12)


def test_periodic_neighbour_list_equals_all_pairs_in_a_deforming_cell():
    """Random assembly under compression + shear: the jax-md periodic list (rebuilt on drift and on
    cell deformation) gives the same trajectory as all pairs."""
    rng = np.random.default_rng(3)
    n, side = 120, 16 * R
    x = rng.random((n, 3)) * side
    keep = [0]
    for i in range(1, n):
        d = x[keep] - x[i]
        d -= side * np.round(d / side)
        if np.all(np.linalg.norm(d, axis=1) > 2.05 * R):
            keep.append(i)
    x = x[keep]
    v = rng.normal(0, 0.05, x.shape)
    lg = np.array([[-20.0, 40.0, 0.0], [0.0, -20.0, 0.0], [0.0, 0.0, -20.0]])
    cell = Cell.create(np.diag([side] * 3), lg)
    out = {}
    for brute in (True, False):
        system, sim = _scene(x, v, np.zeros_like(x), cell, dt=1e-6, brute_force=brute, capacity_multiplier=4.0)
        sim, _ = jd.run(system, sim, 3000, record_every=1000)
        out[brute] = sim
    assert out[False].neighbours.idx.shape[1] < out[True].neighbours.idx.shape[1]
    assert not np.array_equal(out[False].neighbours.reference_shape, np.diag([side] * 3))  # rebuilt after deforming
    np.testing.assert_allclose(out[False].state.position, out[True].state.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[False].state.force, out[True].state.force, rtol=1e-8, atol=1e-10 * float(np.abs(out[True].state.force).max()))
    assert float(np.abs(out[True].state.force).max()) > 0


def test_bad_cells_are_refused():
    with pytest.raises(ValueError, match="upper triangular"):
        Cell.create(np.array([[1.0, 0.0], [0.1, 1.0]]))
    with pytest.raises(ValueError, match="velocity_gradient must be upper triangular"):
        Cell.create(np.eye(2), np.array([[0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="positive diagonal"):
        Cell.create([1.0, -1.0])
    with pytest.raises(ValueError, match="too small"):
        _scene(np.zeros((2, 3)), None, None, Cell.create([3 * R, 10 * R, 10 * R]))
    mats = jd.Materials.create(**MATS)
    with pytest.raises(ValueError, match="cannot be combined"):
        jd.State.create(np.zeros((1, 3)), R, mats, walls=jd.box_walls(np.zeros(3), np.ones(3)), cell=Cell.create([1.0, 1.0, 1.0]))


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_closed_form_inverse_and_transform_match_linalg(dim):
    """cell.inverse (adjugate) and cell.transform (written-out m v) equal numpy's inv and v @ m.T."""
    from jaxdem.cell import inverse, transform

    rng = np.random.default_rng(dim)
    m = rng.normal(size=(dim, dim)) + 3 * np.eye(dim)
    v = rng.normal(size=(5, 4, dim))
    np.testing.assert_allclose(np.asarray(inverse(jnp.asarray(m))), np.linalg.inv(m), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(np.asarray(transform(jnp.asarray(m), jnp.asarray(v))), v @ m.T, rtol=1e-13, atol=1e-14)
    g = jax.jacfwd(lambda a: inverse(a))(jnp.asarray(m))  # d(m^-1)/dm = -m^-1 dm m^-1
    mi = np.linalg.inv(m)
    np.testing.assert_allclose(np.asarray(g), -np.einsum("ik,lj->ijkl", mi, mi), rtol=1e-12, atol=1e-13)
