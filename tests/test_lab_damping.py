"""Numerical damping (O'Sullivan 2011 §2.7) against closed forms, and its input checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd

ROLL = jax.jit(jd.rollout, static_argnums=2)


def _particle(damping, force=1e-3, dt=1e-4, v0=0.0):
    mats = jd.Materials.create(1e8, 0.3, 2500.0)
    state = jd.State.create(np.zeros((1, 3)), 1e-3, mats, velocity=[[v0, 0.0, 0.0]])
    system = jd.System(jd.ContactModel(jd.Hertz()), mats, jnp.asarray(dt), applied_force=jnp.asarray([[force, 0.0, 0.0]]), damping=damping)
    return system, jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)


def test_local_damping_removes_the_fraction_alpha_of_a_driving_force():
    """Moving along a constant force F, the damped particle accelerates at (1 - alpha) F / m exactly."""
    system, sim = _particle(jd.LocalDamping(0.7), v0=1e-3)
    m = float(sim.state.mass[0])
    sim = ROLL(system, sim, 200)
    assert float(sim.state.velocity[0, 0]) == pytest.approx(1e-3 + 0.3 * 1e-3 / m * 200 * 1e-4, rel=1e-12, abs=0.0)


def test_viscous_damping_reaches_the_terminal_velocity():
    """m dv/dt = F - c m v: v -> F / (c m)."""
    c = 50.0
    system, sim = _particle(jd.ViscousDamping(c))
    m = float(sim.state.mass[0])
    sim = ROLL(system, sim, 20_000)  # 40 time constants
    assert float(sim.state.velocity[0, 0]) == pytest.approx(1e-3 / (c * m), rel=1e-6)


def test_damping_inputs_are_checked():
    with pytest.raises(ValueError, match="LocalDamping.coefficient must be in"):
        _particle(jd.LocalDamping(1.5))
    with pytest.raises(ValueError, match="ViscousDamping.rate"):
        _particle(jd.ViscousDamping(-1.0))
    mats = jd.Materials.create(1e8, 0.3, 2500.0)
    state = jd.State.create(np.zeros((1, 3)), 1e-3, mats)
    system = jd.System(jd.ContactModel(jd.Hertz()), mats, jnp.asarray(1e-4), track_energy=True, damping=jd.LocalDamping(0.5))
    with pytest.raises(ValueError, match="track_energy"):
        jd.init(system, state, check=False)
