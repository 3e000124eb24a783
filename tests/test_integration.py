"""Integrator convergence order, and gradients through the rollout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from helpers import two_sphere_impact


def _resting_sphere(dt, friction=0.0):
    """A Hertz sphere bouncing gently on a floor without leaving it (smooth forces)."""
    r = 1e-3
    mats = jd.Materials.create(1e6, 0.3, 2500.0, friction=friction, restitution=1.0)
    state = jd.State.create([[0.0, 0.0, r]], r, mats, velocity=[[0.01, 0.0, 0.0]], angular_velocity=[[0.0, 0.0, 3.0]],
                            walls=jd.Planes.create([0, 0, 0], [0, 0, 1]))
    m = float(state.mass[0])
    e_star = 1e6 / (2 * (1 - 0.09))
    delta_eq = (m * 9.81 / (4 / 3 * e_star * np.sqrt(r))) ** (2 / 3)
    state = state.replace(position=state.position.at[0, 2].set(r - 1.6 * delta_eq))
    model = jd.ContactModel(jd.Hertz(), jd.Mindlin(damped=False) if friction else None)
    system = jd.System(model, mats, jnp.asarray(dt), jnp.asarray([0.0, 0.0, -9.81]))
    return system, state


def test_velocity_verlet_is_second_order():
    t_end = 2e-3  # about three oscillation periods
    errors, dts = [], []
    ref = None
    for n in (3200, 1600, 800, 400, 200):
        system, state = _resting_sphere(t_end / n)
        sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True))
        sim, _ = jd.run(system, sim, n)
        z = float(sim.state.position[0, 2])
        if ref is None:
            ref = z
            continue
        errors.append(abs(z - ref))
        dts.append(t_end / n)
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 1.8 < slope < 2.2, (slope, errors)


def test_gradient_of_rebound_speed_wrt_restitution():
    """v_out = e v_in for Hertz with LIGGGHTS damping, so d v_out / d e = v_in.

    The gradient is the exact derivative of the discrete map (it equals central
    differences); the discrete map's derivative approaches v_in as dt -> 0
    (3.4 % off at dt = t_c/200, 0.3 % at t_c/1000): the step in which the
    contact ends is where the discretisation shows.
    """
    system, state, search, _ = two_sphere_impact(0.2, restitution=0.5, dt_fraction=0.001)
    sim = jd.init(system, state, search)

    def rebound(e):
        mats = system.materials.replace(restitution=jnp.full((1, 1), e))
        s = jd.rollout(system.replace(materials=mats), sim, 2000, checkpoint_every=100)
        return s.state.velocity[1, 0] - s.state.velocity[0, 0]

    value, grad = jax.value_and_grad(rebound)(0.5)
    np.testing.assert_allclose(value, 0.1, rtol=2e-3)
    np.testing.assert_allclose(grad, 0.2, rtol=1e-2)
    fd = (rebound(0.5 + 1e-5) - rebound(0.5 - 1e-5)) / 2e-5
    np.testing.assert_allclose(grad, fd, rtol=1e-4)


@pytest.mark.parametrize("leaf", ["young", "poisson", "friction", "restitution"])
def test_gradients_are_finite_and_match_finite_differences(leaf):
    """A frictional oblique impact: every material leaf gets a finite, correct gradient."""
    system, state, search, _ = two_sphere_impact(0.2, restitution=0.6, dt_fraction=0.005, tangential=jd.Mindlin(), friction=0.3)
    state = state.replace(velocity=state.velocity.at[0, 1].set(0.05), angular_velocity=state.angular_velocity.at[1, 2].set(5.0))
    sim = jd.init(system, state, search)
    base = getattr(system.materials, leaf)

    def spin_out(x):
        mats = system.materials.replace(**{leaf: jnp.full_like(base, x)})
        s = jd.rollout(system.replace(materials=mats), sim, 300)
        return s.state.angular_velocity[0, 2] + 0.1 * s.state.velocity[0, 0]

    x0 = float(base.ravel()[0])
    g = jax.grad(spin_out)(x0)
    h = 1e-5 * abs(x0)
    fd = (spin_out(x0 + h) - spin_out(x0 - h)) / (2 * h)
    assert np.isfinite(g)
    np.testing.assert_allclose(g, fd, rtol=2e-3, atol=1e-8 * abs(fd) + 1e-12)


def test_a_shorter_last_chunk_reuses_the_compiled_chunk():
    """7 records in chunks of 3 (3 + 3 + 1): one compiled program, and the records equal one chunk of 7."""
    from jaxdem import simulate

    system, state, search, _ = two_sphere_impact(0.2)
    sim = jd.init(system, state, search)
    jax.clear_caches()
    chunked_sim, chunked = jd.run(system, sim, 70, record_every=10, record=("position",), records_per_chunk=3)
    assert simulate._chunk._cache_size() == 1
    whole_sim, whole = jd.run(system, sim, 70, record_every=10, record=("position",), records_per_chunk=7)
    np.testing.assert_array_equal(chunked.step, np.arange(10, 71, 10))
    np.testing.assert_array_equal(chunked["position"], whole["position"])
    np.testing.assert_array_equal(chunked_sim.state.position, whole_sim.state.position)
