"""Gradients through rollouts: AD against central finite differences (float64, relative 1e-4), windowed
backpropagation against its closed form, and checkpointing memory."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import two_sphere_impact

import jaxdem as jd
from jaxdem.calibrate import lab_rollout, windowed_scan
from jaxdem.calibrate.labtest import curves
from jaxdem.lab import scenes
from jaxdem.lab.control import Stage, start

RTOL = 1e-4


def assert_grad_matches_fd(fn, x, rel=1e-6):
    """jax.grad of a scalar fn of a parameter vector x against central differences, component by component."""
    x = np.asarray(x, dtype=float)
    g = np.asarray(jax.jit(jax.grad(fn))(jnp.asarray(x)))
    f = jax.jit(fn)
    ref = []
    for i in range(x.size):
        h = rel * max(abs(x[i]), 1.0)
        e = np.eye(x.size)[i] * h
        ref.append((float(f(x + e)) - float(f(x - e))) / (2 * h))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, ref, rtol=RTOL)
    return g


# --- windowed backpropagation: closed form on a linear recurrence


@pytest.mark.parametrize("window", [None, 5, 10, 40])
def test_windowed_gradient_of_linear_recurrence(window):
    """x_{k+1} = a x_k + theta: dy/dtheta of y = x_n is sum_{j<n} a^j exactly, and sum_{j<W} a^j truncated."""
    a, n = 0.9, 40

    def y(theta):
        return windowed_scan(lambda x: a * x + theta, jnp.asarray(1.0), n, 5, lambda x: x, window)[1][-1]

    expected = sum(a**j for j in range(n if window is None else window))
    np.testing.assert_allclose(jax.grad(y)(0.3), expected, rtol=1e-13)
    # the forward value is not affected by the truncation
    np.testing.assert_allclose(y(0.3), a**n + 0.3 * sum(a**j for j in range(n)), rtol=1e-13)
    # forward mode sees the same truncation
    np.testing.assert_allclose(jax.jvp(y, (0.3,), (1.0,))[1], expected, rtol=1e-13)


def test_windowed_scan_records_and_validation():
    _, rec = windowed_scan(lambda x: x + 1.0, jnp.asarray(0.0), 12, 3, lambda x: x, window=6)
    np.testing.assert_allclose(rec, [3, 6, 9, 12])
    with pytest.raises(ValueError, match="window"):
        windowed_scan(lambda x: x, jnp.asarray(0.0), 12, 3, window=4)
    with pytest.raises(ValueError, match="record_every"):
        windowed_scan(lambda x: x, jnp.asarray(0.0), 10, 3)


# --- AD vs central differences on short rollouts


LEAVES = ["young", "poisson", "friction", "restitution"]


def test_oblique_impact_gradients():
    """Two spheres, oblique frictional (Mindlin) impact: rebound spin and speeds w.r.t. E, nu, mu and e."""
    system, state, search, _ = two_sphere_impact(0.2, restitution=0.6, dt_fraction=0.005, tangential=jd.Mindlin(), friction=0.3)
    state = state.replace(velocity=state.velocity.at[0, 1].set(0.05))
    sim = jd.init(system, state, search)
    mats0 = system.materials

    def out(x):
        mats = mats0.replace(**{leaf: jnp.full_like(getattr(mats0, leaf), x[i]) for i, leaf in enumerate(LEAVES)})
        s = jd.rollout(system.replace(materials=mats), sim, 300, checkpoint_every=50)
        return s.state.angular_velocity[0, 2] * 1e-2 + s.state.velocity[0, 0] + s.state.velocity[0, 1]

    assert_grad_matches_fd(out, [float(getattr(mats0, leaf).ravel()[0]) for leaf in LEAVES])


def _sliding_sphere(friction=0.4, speed=0.05):
    """A sphere resting on a floor (Hertz-Mindlin, gravity) given a horizontal speed: it slides, then rolls."""
    r = 1e-3
    mats = jd.Materials.create([1e7, np.inf], 0.3, 2500.0, friction=friction, restitution=0.5)
    state = jd.State.create([[0.0, 0.0, r]], r, mats, velocity=[[speed, 0.0, 0.0]], walls=jd.Planes.create([0, 0, 0], [0, 0, 1], material=1))
    m = float(state.mass[0])
    e_star = 1e7 / (1 - 0.09)
    delta = (m * 9.81 / (4 / 3 * e_star * np.sqrt(r))) ** (2 / 3)
    state = state.replace(position=state.position.at[0, 2].set(r - delta))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(2e-6), jnp.asarray([0.0, 0.0, -9.81]))
    return system, state


def test_sliding_sphere_gradients_wrt_friction_and_initial_speed():
    """d(distance)/d mu and d(distance)/d v0 of a sphere sliding on a plane (contact parameter and initial state)."""
    system, state = _sliding_sphere()
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True)
    sim = jd.init(system, state, search)
    n = 1500

    def distance(x):
        mu, v0 = x[0], x[1]
        mats = system.materials.replace(friction=system.materials.friction.at[0, 1].set(mu).at[1, 0].set(mu))
        s0 = sim.replace(state=sim.state.replace(velocity=sim.state.velocity.at[0, 0].set(v0)))
        return jd.rollout(system.replace(materials=mats), s0, n, checkpoint_every=100).state.position[0, 0]

    g_mu, g_v = assert_grad_matches_fd(distance, [0.4, 0.05])
    # sliding phase: x = v0 t - mu g t^2 / 2, so dx/dmu ~ -g t^2/2 and dx/dv0 ~ t while it still slides
    t = n * 2e-6
    np.testing.assert_allclose(g_mu, -9.81 * t**2 / 2, rtol=0.05)
    np.testing.assert_allclose(g_v, t, rtol=0.05)


@pytest.fixture(scope="module")
def compression():
    """Nine disks in a periodic cell, compressed isotropically to contact (a few-particle lab test)."""
    system, lab = scenes.periodic_specimen(n=9, dim=2, seed=3, fraction=0.45, young=1e8, friction=0.3)
    lab, _ = scenes.consolidate(system, lab, 20.0, friction=0.3, max_rate=20.0, record_every=200)
    return system, lab


def test_few_particle_compression_gradients(compression):
    """Mean stress ratio and final q of a short biaxial compression w.r.t. log E, mu and the loading rate."""
    system, lab = compression
    h0 = lab.sim.state.cell.shape
    base = Stage.create([True, False], [0.0, -1.0], 20.0, max_rate=100.0)

    def out(x):
        mats = system.materials.replace(young=jnp.exp(x[0])[None], friction=jnp.full((1, 1), x[1]))
        s = system.replace(materials=mats)
        stage = base.replace(strain_rate=base.strain_rate * x[2])
        _, rec = lab_rollout(s, start(s, lab.sim), [(stage, 300)], 50)
        c = curves(rec, h0)
        return jnp.mean(c["stress_ratio"]) + c["q"][-1] / 20.0

    assert_grad_matches_fd(out, [np.log(1e8), 0.3, 5.0])


def test_checkpointing_reduces_gradient_memory():
    """Reverse-mode temporaries of a 1,000-step impact rollout: checkpointed blocks of 50 steps need far less."""
    system, state, search, _ = two_sphere_impact(0.2, restitution=0.6, dt_fraction=0.005, tangential=jd.Mindlin(), friction=0.3)
    sim = jd.init(system, state, search)

    def loss(e, checkpoint):
        mats = system.materials.replace(restitution=jnp.full((1, 1), e))
        _, rec = windowed_scan(lambda c: jd.step(system.replace(materials=mats), c), sim, 1000, 50,
                                   lambda c: c.state.velocity[0, 0], None, checkpoint)
        return jnp.sum(rec)

    def temp(checkpoint):
        return jax.jit(jax.grad(loss), static_argnums=1).lower(0.6, checkpoint).compile().memory_analysis().temp_size_in_bytes

    full, blocks = temp(False), temp(True)
    assert blocks < 0.2 * full, (blocks, full)
