"""Per-particle orientation: exact accumulation at constant spin, rolling without slip, records, results files and resume."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import config, io, job, plot, quaternion
from jaxdem.state import rotation_angle

R = 0.01


def _free_spinner(dim, spin, orientation=True):
    mats = jd.Materials.create(7e10, 0.3, 2600.0, friction=0.5)
    x = np.zeros((2, dim))
    x[1, 0] = 10 * R  # two particles far apart: no contact, no torque
    state = jd.State.create(x, R, mats, angular_velocity=spin, orientation=orientation)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1e-6))
    return system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True)


def test_orientation_is_off_by_default_and_compiles_nothing():
    system, state, search = _free_spinner(3, [[1.0, 0.0, 0.0]], orientation=False)
    assert state.orientation is None
    sim = jd.init(system, state, search)
    assert jd.step(system, sim).state.orientation is None
    with pytest.raises(ValueError, match="orientation=True"):
        jd.run(system, sim, 10, record=("orientation",))


def test_constant_spin_2d_accumulates_theta_equal_omega_t():
    w = np.array([[3.0], [-7.5]])
    system, state, search = _free_spinner(2, w)
    _, traj = jd.run(system, jd.init(system, state, search), 1000, record_every=250, record=("orientation",))
    t = traj.time[:, None, None]
    np.testing.assert_allclose(traj["orientation"], w[None] * t, rtol=1e-12, atol=0)
    assert traj["orientation"].shape == (4, 2, 1)


def test_constant_spin_3d_quaternion_equals_exp_of_omega_t_over_2():
    w = np.array([[1.0e3, -2.0e3, 0.5e3], [0.0, 0.0, 4.0e3]])  # rad/s: several turns in 1000 steps of 1 us
    system, state, search = _free_spinner(3, w)
    _, traj = jd.run(system, jd.init(system, state, search), 1000, record_every=500, record=("orientation",))
    for t, q in zip(traj.time, traj["orientation"]):
        np.testing.assert_allclose(q, np.asarray(quaternion.exp(0.5 * t * jnp.asarray(w))), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    # the angle of the net rotation is |w| t modulo 2 pi, reported in [0, 2 pi]
    np.testing.assert_allclose(rotation_angle(traj["orientation"][-1]), _net_angle(np.linalg.norm(w, axis=1) * traj.time[-1]), atol=1e-10)


def _net_angle(phi):
    """The angle 2 atan2(|sin phi/2|, cos phi/2) that a continuous rotation by phi reports."""
    return 2 * np.arctan2(np.abs(np.sin(phi / 2)), np.cos(phi / 2))


@pytest.mark.parametrize("dim", [2, 3])
def test_rolling_sphere_rotation_equals_distance_over_radius(dim):
    """A sphere rolling without slip on a plane turns by distance / R (to the overlap delta/R ~ 1e-4:
    the contact point is R - delta below the centre, so the exact ratio is R / (R - delta))."""
    young = 1e9
    mats = jd.Materials.create(young, 0.3, 2600.0, friction=0.5, restitution=0.5)
    e_star = young / (2 * (1 - 0.09))
    mass = 4 / 3 * np.pi * R**3 * 2600.0
    delta = (mass * 9.81 / (4 / 3 * e_star * np.sqrt(R))) ** (2 / 3)  # static Hertz overlap
    v0 = 1.0
    x = np.zeros((1, dim))
    x[0, -1] = R - delta
    v = np.zeros((1, dim))
    v[0, 0] = v0
    spin = [[-v0 / (R - delta)]] if dim == 2 else [[0.0, v0 / (R - delta), 0.0]]  # no slip at the contact point
    gravity = np.zeros(dim)
    gravity[-1] = -9.81
    state = jd.State.create(x, R, mats, velocity=v, angular_velocity=spin, walls=jd.Planes.create(np.zeros(dim), np.eye(dim)[-1]),
                            orientation=True)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1.0), jnp.asarray(gravity))
    system = system.replace(dt=jnp.asarray(0.39 * jd.stable_step(system, state)))  # the sticking Mindlin spring's limit
    n = round(2.0 * R / v0 / float(system.dt))  # two radii: 2 rad
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True))
    sim = jd.rollout(system, sim, n)
    distance = float(sim.state.position[0, 0])
    turned = float(rotation_angle(sim.state.orientation)[0])
    turned = -turned if dim == 2 else turned  # rolling in +x turns clockwise about z
    assert distance > 1.9 * R
    np.testing.assert_allclose(turned, distance / R, rtol=3 * delta / R)
    np.testing.assert_allclose(turned, distance / (R - delta), rtol=1e-5)
    if dim == 3:  # about the y axis only
        q = np.asarray(sim.state.orientation[0])
        np.testing.assert_allclose(q[[1, 3]], 0.0, atol=1e-12)


FIELDS = ["position", "orientation", "contacts"]


def _cfg(steps):
    # two spinning spheres grazing past each other: friction changes their spins mid-run
    particles = {"kind": "explicit", "position": [[0.0, 0.0, 0.0], [0.019995, 0.0005, 0.0], [0.05, 0.0, 0.0]], "radius": 0.01,
                 "velocity": [[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [0.0, 0.0, 0.0]],
                 "angular_velocity": [[0.0, 0.0, 300.0], [100.0, 0.0, 0.0], [0.0, -50.0, 50.0]]}
    return config.validate({"particles": particles, "materials": {"friction": 0.5}, "contact": {"tangential": "mindlin"}, "gravity": "none",
                            "time": {"steps": steps, "dt": 2e-7}, "record": {"fields": FIELDS, "every": 100, "chunk": 1}})


def test_orientation_in_results_file_and_resume_is_bit_identical(tmp_path):
    full, full_path = job.run(_cfg(400), out=tmp_path / "full", progress=False)
    _, path = job.run(_cfg(200), out=tmp_path / "half", progress=False)
    resumed, _ = job.resume(path, extra_steps=200, progress=False)
    np.testing.assert_array_equal(resumed.state.orientation, full.state.orientation)
    ds = io.open(full_path)
    assert ds["orientation"].dims == ("time", "particle", "quaternion")
    assert list(ds["quaternion"].values) == ["w", "x", "y", "z"]
    np.testing.assert_array_equal(ds["orientation"].values[-1], np.asarray(full.state.orientation))
    np.testing.assert_array_equal(io.open(path)["orientation"].values, ds["orientation"].values)
    assert np.all(rotation_angle(ds["orientation"].values[-1]) > 0)
    assert plot.rotations(ds["position"].values[-1], ds["radius"].values, ds["orientation"].values[-1], path=tmp_path / "r.png",
                          axis=2, at=0.0).exists()
    ds.close()


def test_orientation_2d_dataset_uses_rotation_axis():
    system, state, search = _free_spinner(2, [[1.0], [2.0]])
    sim, traj = jd.run(system, jd.init(system, state, search), 10, record=("orientation",))
    ds = io.to_dataset(traj, sim.state)
    assert ds["orientation"].dims == ("time", "particle", "rotation")


def test_orientation_shape_is_validated():
    _, state, _ = _free_spinner(3, [[0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="State.orientation must have shape"):
        state.replace(orientation=jnp.zeros((2, 3))).validate()


def test_orientation_gradient_is_finite_at_zero_spin():
    """exp(dt w / 2) uses sinc, so d q / d w is finite at w = 0 (no NaN through a rollout from rest)."""
    g = jax.grad(lambda w: jnp.sum(quaternion.integrate(jnp.asarray([1.0, 0, 0, 0]), w, 0.1) * jnp.asarray([0.0, 1.0, 1.0, 1.0])))(jnp.zeros(3))
    np.testing.assert_allclose(g, [0.05, 0.05, 0.05], rtol=1e-12)
