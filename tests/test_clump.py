"""Rigid clumps: geometry against closed forms, torque-free rigid-body motion, contacts, gradients."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import ellipk

import jaxdem as jd
from jaxdem import clump, quaternion

MM = 1e-3
RHO = 2500.0


# --- geometry -------------------------------------------------------------------------------------------


def test_two_touching_spheres_inertia_matches_closed_form():
    """Touching equal spheres (d = 2r): I_axial = 2 (2/5 m r^2), I_perp = 2 (2/5 m r^2 + m r^2)."""
    r = 1.3 * MM
    m = RHO * 4 / 3 * np.pi * r**3
    mass, com, tensor = clump.geometry([[0, 0, 0], [2 * r, 0, 0]], [r, r], RHO)
    np.testing.assert_allclose(mass, 2 * m, rtol=1e-14)
    np.testing.assert_allclose(com, [r, 0, 0], rtol=1e-14)
    np.testing.assert_allclose(np.diag(tensor), [2 * 0.4 * m * r**2, 2 * (0.4 + 1) * m * r**2, 2 * (0.4 + 1) * m * r**2], rtol=1e-13)
    np.testing.assert_allclose(tensor - np.diag(np.diag(tensor)), 0.0, atol=1e-16 * m * r**2)


def _lens_volume(a, b, d):
    """Volume of the intersection of two balls (closed form, e.g. Weisstein's sphere-sphere intersection)."""
    return np.pi * (a + b - d) ** 2 * (d * d + 2 * d * (a + b) - 3 * (a - b) ** 2) / (12 * d)


@pytest.mark.parametrize("b,d", [(1.0, 1.2), (0.7, 1.0), (0.6, 1.5)])
def test_two_overlapping_spheres_are_lens_corrected(b, d):
    """Overlapping pair: mass = rho (V_a + V_b - V_lens) exactly; centre and inertia equal the voxel
    integration of the union to its resolution; summing the members (YADE's default) overcounts the lens."""
    a = 1.0
    centres = np.array([[0.0, 0.0, 0.0], [0.0, d, 0.0]]) * MM  # along y: the closed form is not tied to an axis
    radii = np.array([a, b]) * MM
    mass, com, tensor = clump.geometry(centres, radii, RHO)
    union = 4 / 3 * np.pi * (a**3 + b**3) - _lens_volume(a, b, d)
    np.testing.assert_allclose(mass, RHO * union * MM**3, rtol=1e-13)
    vm, vcom, vtensor = clump.geometry(centres, radii, RHO, method="voxel", resolution=96)
    np.testing.assert_allclose(vm, mass, rtol=2e-3)
    np.testing.assert_allclose(vcom, com, atol=2e-3 * MM)
    np.testing.assert_allclose(vtensor, tensor, atol=3e-3 * np.max(tensor))
    sm, _, stensor = clump.geometry(centres, radii, RHO, method="sum")
    assert sm > mass * (1 + 0.5 * _lens_volume(a, b, d) / union)
    assert stensor[0, 0] > tensor[0, 0]


def test_coincident_spheres_are_one_sphere():
    """d -> 0: the union of two equal balls is one ball, I = 2/5 M r^2 about every axis."""
    mass, _, tensor = clump.geometry([[0, 0, 0], [0, 0, 1e-9 * MM]], [MM, MM], RHO)
    m = RHO * 4 / 3 * np.pi * MM**3
    np.testing.assert_allclose(mass, m, rtol=1e-8)
    np.testing.assert_allclose(np.diag(tensor), 0.4 * m * MM**2, rtol=1e-8)


def test_three_overlapping_spheres_need_the_voxel_method():
    centres, radii = [[0, 0, 0], [1.2, 0, 0], [0, 1.2, 0]], [1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="method='voxel'"):
        clump.geometry(centres, radii, RHO)
    with pytest.raises(ValueError, match="method must be one of"):
        clump.geometry(centres, radii, RHO, method="pfc")


ASYMMETRIC = (np.array([[0.0, 0.0, 0.0], [2.2, 0.0, 0.0], [0.0, 1.7, 0.0]]) * MM, np.array([1.0, 0.8, 0.5]) * MM)  # I1 < I2 < I3


def _mats():
    return jd.Materials.create(1e7, 0.3, RHO, friction=0.5, restitution=0.5)


def test_attach_puts_the_body_frame_on_the_principal_axes():
    mats = _mats()
    centres, radii = ASYMMETRIC
    turn = np.asarray(quaternion.normalise(jnp.asarray([0.3, -0.5, 0.8, 0.1])))
    x, r, body = clump.place(centres, radii, [[0.01, 0.02, 0.03]], [turn])
    state = clump.attach(jd.State.create(x, r, mats), mats, body)
    c = state.clumps
    mass, com, tensor = clump.geometry(x, r, RHO)
    np.testing.assert_allclose(float(c.mass[0]), mass, rtol=1e-14)
    np.testing.assert_allclose(c.position[0], com, rtol=1e-13)
    rot = np.asarray(quaternion.matrix(c.orientation[0]))
    np.testing.assert_allclose(rot @ np.diag(np.asarray(c.inertia[0])) @ rot.T, tensor, rtol=1e-10, atol=1e-12 * np.max(tensor))
    assert 0 < c.inertia[0, 0] < c.inertia[0, 1] < c.inertia[0, 2]
    np.testing.assert_allclose(state.position, x, atol=1e-15)  # members where they were placed
    # lumped member masses: the body's mass and centre of mass exactly
    np.testing.assert_allclose(float(jnp.sum(state.mass)), mass, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(state.mass) @ x / mass, com, atol=1e-15)


def test_attach_refuses_bad_input():
    mats = _mats()
    centres, radii = ASYMMETRIC
    state = jd.State.create(centres, radii, mats)
    with pytest.raises(ValueError, match="body must have one entry per particle"):
        clump.attach(state, mats, [0, 0])
    with pytest.raises(ValueError, match="clump indices 0 .. B-1"):
        clump.attach(state, mats, [0, 2, 2])
    with pytest.raises(ValueError, match="cannot be driven"):
        clump.attach(state.replace(driven=jnp.asarray([True, False, False])), mats, [0, 0, 0])
    with pytest.raises(ValueError, match="method='voxel'"):
        clump.attach(jd.State.create(centres * 0.4, radii, mats), mats, [0, 0, 0])


# --- torque-free rigid-body motion -------------------------------------------------------------------------


def _top(spin_body, method="exact"):
    """The asymmetric clump alone (no contacts, no gravity), spinning at ``spin_body`` in its principal frame."""
    mats = _mats()
    centres, radii = ASYMMETRIC
    state = clump.attach(jd.State.create(centres, radii, mats), mats, [0, 0, 0], method=method)
    c = state.clumps
    spin = quaternion.rotate(c.orientation, jnp.asarray([spin_body], float))
    state = clump.follow(state.replace(clumps=c.replace(angular_velocity=spin)))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1e-3))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)
    return system, sim


@partial(jax.jit, static_argnames="n_records")
def _spin_history(system, sim, n_records, every):
    """Body-frame spins every ``every`` steps, and the largest kinetic-energy and angular-momentum errors on the way."""
    e0, l0 = clump.kinetic_energy(sim.state)[1], clump.angular_momentum(sim.state)[0]

    def one(carry, _):
        s, de, dl = carry
        s = jax.lax.fori_loop(0, every, lambda _, x: jd.step(system, x), s)
        de = jnp.maximum(de, jnp.abs(clump.kinetic_energy(s.state)[1] - e0) / e0)
        dl = jnp.maximum(dl, jnp.linalg.norm(clump.angular_momentum(s.state)[0] - l0) / jnp.linalg.norm(l0))
        w = quaternion.rotate_inverse(s.state.clumps.orientation, s.state.clumps.angular_velocity)[0]
        return (s, de, dl), (w, s.state.clumps.orientation[0])

    zero = jnp.zeros(())
    (s, de, dl), (w, q) = jax.lax.scan(one, (sim, zero, zero), None, length=n_records)
    return s, de, dl, w, q


def _euler_reference(inertia, w0, q0, t_end):
    """Euler's equations + dq/dt = q (0, w_body) / 2, solved to 1e-13 (scipy)."""
    i1, i2, i3 = inertia

    def rhs(_, y):
        w, q = y[:3], y[3:]
        dw = [(i2 - i3) * w[1] * w[2] / i1, (i3 - i1) * w[2] * w[0] / i2, (i1 - i2) * w[0] * w[1] / i3]
        dq = 0.5 * np.asarray(quaternion.multiply(jnp.asarray(q), jnp.concatenate([jnp.zeros(1), jnp.asarray(w)])))
        return np.concatenate([dw, dq])

    y = solve_ivp(rhs, (0, t_end), np.concatenate([w0, q0]), method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    return y[:3], y[3:]


def test_torque_free_asymmetric_clump_conserves_energy_and_momentum_at_second_order():
    """Generic spin of an asymmetric top over ~6 turns: world angular momentum conserved to round-off, the
    kinetic energy error bounded and falling as dt^2, the orientation converging to the Euler-equation
    solution as dt^2."""
    w0 = np.array([4.0, 7.0, -5.0])
    system, sim = _top(w0)
    inertia = np.asarray(sim.state.clumps.inertia[0])
    t_end = 4.0
    _, q_ref = _euler_reference(inertia, w0, np.asarray(sim.state.clumps.orientation[0]), t_end)
    energy, orient, dts = [], [], []
    for n in (1000, 2000, 4000):
        dt = t_end / n
        _, de, dl, _, q = _spin_history(system.replace(dt=jnp.asarray(dt)), sim, 20, n // 20)
        assert float(dl) < 2e-15 * n, "angular momentum: exact up to round-off growing with the number of steps"
        energy.append(float(de)), orient.append(min(np.linalg.norm(q[-1] - q_ref), np.linalg.norm(q[-1] + q_ref))), dts.append(dt)
    assert energy[-1] < 1e-5
    assert 1.8 < np.polyfit(np.log(dts), np.log(energy), 1)[0] < 2.2, energy
    assert 1.8 < np.polyfit(np.log(dts), np.log(orient), 1)[0] < 2.2, orient


def _flip_rate(inertia, w):
    """Landau & Lifshitz §37: for M^2 > 2E I2 the intermediate component is W2 sn(tau, k) with
    tau = t sqrt((I3-I2)(M^2-2E I1)/(I1 I2 I3)), k^2 = (I2-I1)(2E I3-M^2)/((I3-I2)(M^2-2E I1)), so it changes
    sign every 2 K(k) in tau; for M^2 < 2E I2 exchange I1 and I3. M^2 - 2E I_k = sum_j I_j (I_j - I_k) w_j^2
    (written so, without cancellation)."""
    i = np.asarray(inertia, float)
    w = np.asarray(w, float)
    if np.sum(i * (i - i[1]) * w**2) < 0:
        i, w = i[::-1], w[::-1]
    gap = lambda k: np.sum(i * (i - i[k]) * w**2)  # M^2 - 2E I_k
    rate = np.sqrt((i[2] - i[1]) * gap(0) / np.prod(i))
    k2 = (i[1] - i[0]) * -gap(2) / ((i[2] - i[1]) * gap(0))
    return 2 * ellipk(k2) / rate


def test_intermediate_axis_spin_flips_with_the_elliptic_period_and_linear_growth_rate():
    """Dzhanibekov effect: spin about the intermediate axis with a 1e-4 perturbation grows at
    lambda = W sqrt((I2-I1)(I3-I2)/(I1 I3)) and flips every 2 K(k) / rate (closed form)."""
    big, eps = 20.0, 20.0e-4
    w0 = np.array([eps, big, eps])
    system, sim = _top(w0)
    inertia = np.asarray(sim.state.clumps.inertia[0])
    dt, every, n = 5e-4, 4, 4000  # 8 s: three flips
    _, de, _, w, _ = _spin_history(system.replace(dt=jnp.asarray(dt)), sim, n, every)
    w = np.asarray(w)
    t = dt * every * np.arange(1, n + 1)
    assert float(de) < 0.1 * (big * dt) ** 2  # the O(dt^2) energy error of the splitting
    # linear growth of the perturbation, fitted where it is between 10x and 1000x its start
    i1, i2, i3 = inertia
    growth = big * np.sqrt((i2 - i1) * (i3 - i2) / (i1 * i3))
    size = np.hypot(w[:, 0] * np.sqrt(i1 * (i2 - i1)), w[:, 2] * np.sqrt(i3 * (i3 - i2)))  # the unstable mode's amplitude
    first = np.argmax(size > 300 * size[0])
    fit = slice(np.argmax(size > 3 * size[0]), first)
    rate = np.polyfit(t[fit], np.log(size[fit]), 1)[0]
    np.testing.assert_allclose(rate, growth, rtol=1e-3)
    # the intermediate spin reverses, again and again, at the closed-form interval
    flips = t[1:][np.diff(np.sign(w[:, 1])) != 0]
    assert len(flips) >= 3, flips
    np.testing.assert_allclose(np.diff(flips), _flip_rate(inertia, w0), rtol=2e-3)  # sampled every 2 ms


@pytest.mark.parametrize("axis", [0, 2])
def test_spin_about_the_minor_or_major_axis_is_stable(axis):
    big, eps = 20.0, 20.0e-4
    w0 = np.full(3, eps)
    w0[axis] = big
    system, sim = _top(w0)
    _, _, _, w, _ = _spin_history(system.replace(dt=jnp.asarray(2.5e-4)), sim, 1000, 16)
    w = np.asarray(w)
    others = np.delete(w, axis, axis=1)
    assert np.max(np.abs(others)) < 10 * eps
    assert np.all(np.sign(w[:, axis]) == 1)


# --- contacts ---------------------------------------------------------------------------------------------


def test_members_of_one_clump_never_interact():
    mats = _mats()
    x = np.array([[0.0, 0.0, 0.0], [1.2, 0.0, 0.0], [0.0, 0.0, 1.9]]) * MM  # 0 and 1 overlap (one clump); 2 touches 0
    state = clump.attach(jd.State.create(x, MM, mats), mats, [0, 0, -1])
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1e-7))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True))
    f = np.asarray(sim.state.force)
    assert f[2, 2] > 0 and f[0, 2] < 0 and f[1, 2] == 0 and f[1, 0] == 0 and f[0, 0] == 0
    np.testing.assert_allclose(f[0] + f[2], 0.0, atol=1e-12 * np.abs(f).max())
    # the body feels the force at member 0, off its centre: a torque r x F about the centre of mass
    force, torque = clump.resultants(sim.state)
    np.testing.assert_allclose(force[0], f[0], rtol=1e-14)
    np.testing.assert_allclose(torque[0], np.cross(np.asarray(state.position[0] - state.clumps.position[0]), f[0]), rtol=1e-12)


def _clump_on_floor(height, restitution=0.3, velocity=None, tangential="mindlin"):
    """A two-sphere clump (overlapping, unequal) lying tilted above a floor, under gravity."""
    mats = jd.Materials.create(1e7, 0.3, RHO, friction=0.5, restitution=restitution)
    centres, radii = np.array([[0.0, 0.0, 0.0], [1.4, 0.0, 0.3]]) * MM, np.array([1.0, 0.7]) * MM
    x, r, body = clump.place(centres, radii, [[0.0, 0.0, height + MM]])
    walls = jd.Planes.create([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    state = clump.attach(jd.State.create(x, r, mats, walls=walls, velocity=velocity), mats, body)
    tangential = jd.Mindlin() if tangential == "mindlin" else tangential
    system = jd.System(jd.ContactModel(jd.Hertz(), tangential), mats, jnp.asarray(1.0), jnp.asarray([0.0, 0.0, -9.81]))
    system = system.replace(dt=jnp.asarray(0.42 * jd.stable_step(system, state)))  # the sticking Mindlin spring's limit
    return system, state, jd.NeighbourSearch.for_particles(x, r, brute_force=True)


def test_clump_dropped_on_a_plane_comes_to_rest_carrying_its_weight():
    system, state, search = _clump_on_floor(0.2 * MM)
    sim = jd.init(system, state, search)
    sim, traj = jd.run(system, sim, 40000, record_every=4000, record=("wall_force", "energy"))
    c = sim.state.clumps
    weight = float(c.mass[0]) * 9.81
    ke = traj["energy_kinetic_translational"] + traj["energy_kinetic_rotational"]
    assert ke[0] > 1e3 * ke[-1]
    assert ke[-1] < 1e-6 * weight * 0.2 * MM  # at rest: a millionth of the drop's potential energy left
    np.testing.assert_allclose(-traj["wall_force"][-1, 0, 2], weight, rtol=1e-4)
    assert np.all(np.asarray(sim.state.position[:, 2]) < np.asarray(sim.state.radius))  # both members on the floor
    np.testing.assert_allclose(float(jnp.sum(sim.state.mass)), float(c.mass[0]), rtol=1e-13)


def test_gradient_through_a_clump_rollout_equals_central_differences():
    """d(height, spin after the first bounce)/d(restitution) of a tilted clump landing on a plane with
    Hertz-Mindlin contacts (the off-centre contact force spins it): reverse mode equals central differences.
    (It was frictionless while reverse-mode gradients through Mindlin wall contacts came out NaN; not reproduced
    since the twenty-second session's check, docs/clumps.md.)"""
    system, state, search = _clump_on_floor(0.02 * MM, restitution=0.5, tangential="mindlin")
    sim = jd.init(system, state, search)

    def landing(e):
        mats = system.materials.replace(restitution=jnp.full((1, 1), e))
        c = jd.rollout(system.replace(materials=mats), sim, 300).state.clumps  # mid-contact (it starts at step ~170)
        return c.position[0, 2] + MM * 1e-2 * c.angular_velocity[0, 1]

    g = jax.jit(jax.grad(landing))(0.5)
    h, forward = 1e-4, jax.jit(landing)
    fd = (forward(0.5 + h) - forward(0.5 - h)) / (2 * h)
    assert np.isfinite(float(g)) and abs(float(g)) > 1e-9
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-5)


# --- 2D -----------------------------------------------------------------------------------------------------


def test_2d_clump_spins_rigidly_at_constant_rate():
    mats = _mats()
    centres, radii = np.array([[0.0, 0.0], [1.5, 0.0], [0.0, 2.0]]) * MM, np.array([1.0, 0.8, 0.6]) * MM
    state = clump.attach(jd.State.create(centres, radii, mats), mats, [0, 0, 0], method="voxel", resolution=64,
                         angular_velocity=[[30.0]])
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1e-3))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(centres, state.radius, brute_force=True), check=False)
    end = jd.rollout(system, sim, 500)
    c = end.state.clumps
    np.testing.assert_allclose(float(c.orientation[0, 0]), 30.0 * 0.5, rtol=1e-12)
    theta = 15.0
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    com = np.asarray(state.clumps.position[0])
    np.testing.assert_allclose(end.state.position, com + (centres - com) @ rot.T, atol=1e-12 * MM)
    ke0, ke1 = clump.kinetic_energy(sim.state)[1], clump.kinetic_energy(end.state)[1]
    np.testing.assert_allclose(float(ke1), float(ke0), rtol=1e-13)
