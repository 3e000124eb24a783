"""Stability at the extremes (optimisation issue, item 4): each case is accurate or stops with a clear message.

Two-sphere impacts at dt = t_c / 100 (t_c the Hertz contact duration), measured
against closed forms: the requested restitution, and the maximum overlap of an
elastic Hertz impact, delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5) (Johnson 1985).
Every case runs the same compiled rollout (only leaves change).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import simulate
from helpers import cast

NU, RHO = 0.3, 2500.0
STEPS_PER_CONTACT, STEPS = 100, 240


def impact(young=1e7, radius=1e-3, speed=0.1, restitution=0.5, ratio=1.0, friction=None, angle=0.0, offset=0.0, dtype=jnp.float64):
    """Sphere 1 (radius R) and sphere 0 (radius ratio R) touching, approaching at ``speed``, ``angle`` from the normal.

    ``friction=None``: no tangential law; a number: Hertz-Mindlin with that mu (0 included)."""
    mats = jd.Materials.create(young, NU, RHO, friction=friction or 0.0, restitution=restitution)
    r = np.array([ratio * radius, radius])
    x = np.zeros((2, 3)) + offset
    x[1, 0] += r.sum()
    state = jd.State.create(x, r, mats)
    m = np.asarray(state.mass)
    m_eff, r_eff, e_eff = m.prod() / m.sum(), r.prod() / r.sum(), young / (2 * (1 - NU**2))
    v = np.zeros((2, 3))
    rel = speed * np.array([np.cos(angle), np.sin(angle), 0.0])  # velocity of 0 relative to 1
    v[0], v[1] = rel * m[1] / m.sum(), -rel * m[0] / m.sum()
    state = state.replace(velocity=jnp.asarray(v))
    tc = float(jd.hertz_contact_time(m_eff, r_eff, e_eff, speed))
    model = jd.ContactModel(jd.Hertz(), None if friction is None else jd.Mindlin())
    system = jd.System(model, mats, jnp.asarray(tc / STEPS_PER_CONTACT))
    sim = jd.init(cast(system, dtype), cast(state, dtype), jd.NeighbourSearch.for_particles(x, r, brute_force=True))
    closed = (15 * m_eff * speed**2 / (16 * e_eff * np.sqrt(r_eff))) ** 0.4
    return cast(system, dtype), sim, dict(m=m, r=r, delta=closed, v=v)


@functools.partial(jax.jit, static_argnums=2)
def _roll(system, sim, steps):
    def body(s, _):
        s = simulate.step(system, s)
        d = s.state.position[1] - s.state.position[0]
        return s, jnp.sum(s.state.radius) - jnp.sqrt(jnp.sum(d * d))
    return jax.lax.scan(body, sim, None, length=steps)


def measure(system, sim, separate=True):
    out, overlap = _roll(system, sim, STEPS)
    v0 = np.asarray(sim.state.velocity, float)
    v1 = np.asarray(out.state.velocity, float)
    n = np.array([1.0, 0.0, 0.0])
    e = -((v1[0] - v1[1]) @ n) / ((v0[0] - v0[1]) @ n)
    assert float(np.max(np.asarray(overlap))) > 0, "the impact must happen in the run"
    assert not separate or float(np.asarray(overlap)[-1]) < 0, "the impact must end in the run"
    return dict(e=e, delta=float(np.max(np.asarray(overlap))), out=out)


@pytest.mark.parametrize("young", [1e5, 1e7, 1e9, 1e12])
def test_stiffness_from_1e5_to_1e12_pa(young):
    system, sim, ref = impact(young=young, speed=0.05, restitution=1.0)
    got = measure(system, sim)
    np.testing.assert_allclose(got["delta"], ref["delta"], rtol=2e-3)  # second order: ~1e-3 at t_c/100
    np.testing.assert_allclose(got["e"], 1.0, atol=1e-4)
    damped = measure(*impact(young=young, speed=0.05, restitution=0.5)[:2])
    np.testing.assert_allclose(damped["e"], 0.5, rtol=2e-3)


@pytest.mark.parametrize("radius", [1e-5, 1e-3, 1.0])
def test_radii_from_10_um_to_1_m_in_float32(radius):
    f32 = measure(*impact(radius=radius, speed=0.1, restitution=0.5, dtype=jnp.float32)[:2])
    f64 = measure(*impact(radius=radius, speed=0.1, restitution=0.5)[:2])
    np.testing.assert_allclose(f32["e"], f64["e"], rtol=2e-3)
    np.testing.assert_allclose(f32["delta"], f64["delta"], rtol=2e-3)
    np.testing.assert_allclose(f64["e"], 0.5, rtol=2e-3)


def test_float32_near_the_origin_far_from_it_and_beyond():
    """Plain float32 near the origin; compensated positions (jaxdem.compensated, switched on by init) 1,000 R
    from it; refused beyond their reach; float64 resolves 1 m to 2e-16 m."""
    near = measure(*impact(offset=0.05, dtype=jnp.float32)[:2])  # |x| = 50 R: spacing 3.7e-9 m = 3.7e-6 R
    np.testing.assert_allclose(near["e"], 0.5, rtol=2e-3)
    system, far, _ = impact(offset=1.0, dtype=jnp.float32)
    assert far.state.position_residual is not None
    np.testing.assert_allclose(measure(system, far)["e"], 0.5, rtol=2e-3)
    with pytest.raises(ValueError, match=r"float32 coordinates reach \|x\| = 100 m.*Use float64"):
        impact(offset=100.0, dtype=jnp.float32)
    far64 = measure(*impact(offset=1.0)[:2])
    np.testing.assert_allclose(far64["e"], 0.5, rtol=2e-3)


def test_size_ratio_1_to_10():
    got = measure(*impact(ratio=10.0, restitution=0.5)[:2])
    np.testing.assert_allclose(got["e"], 0.5, rtol=2e-3)
    system, sim, ref = impact(ratio=10.0, restitution=1.0)
    np.testing.assert_allclose(measure(system, sim)["delta"], ref["delta"], rtol=2e-3)


def test_deep_impact_to_a_tenth_of_the_radius():
    """delta_max / R = 0.1 needs v ~ 1.6 m/s at E = 10 MPa; the Hertz law still gives the closed-form overlap."""
    speed = 1.6
    system, sim, ref = impact(speed=speed, restitution=1.0)
    assert 0.09 < ref["delta"] / 1e-3 < 0.11
    np.testing.assert_allclose(measure(system, sim)["delta"], ref["delta"], rtol=2e-3)


def kinetic(out, m, r):
    v, w = np.asarray(out.state.velocity), np.asarray(out.state.angular_velocity)
    return 0.5 * np.sum(m[:, None] * v**2) + 0.5 * np.sum(0.4 * m * r**2 * np.sum(w**2, axis=1))


def test_frictionless_and_very_large_friction():
    """mu = 0 with the Mindlin law compiled: no torque, the same rebound as without a tangential law;
    mu = 1e3 and 1e9: finite, dissipative, and never slipping."""
    angle = np.deg2rad(40.0)
    system, sim, ref = impact(friction=0.0, angle=angle, restitution=1.0)
    smooth = measure(system, sim)["out"]
    assert np.all(np.isfinite(np.asarray(smooth.state.velocity)))
    np.testing.assert_array_equal(np.asarray(smooth.state.angular_velocity), 0.0)
    plain = measure(*impact(friction=None, angle=angle, restitution=1.0)[:2])["out"]  # no tangential law at all
    np.testing.assert_allclose(np.asarray(smooth.state.velocity), np.asarray(plain.state.velocity), rtol=0, atol=1e-15)
    before = 0.5 * (ref["m"].prod() / ref["m"].sum()) * 0.1**2
    np.testing.assert_allclose(kinetic(smooth, ref["m"], ref["r"]), before, rtol=1e-5)  # Verlet's O(dt^2) at t_c/100
    sticky = {mu: measure(*impact(friction=mu, angle=angle)[:2])["out"] for mu in (1e3, 1e9)}
    for out in sticky.values():
        assert np.all(np.isfinite(np.asarray(out.state.velocity)))
        assert kinetic(out, ref["m"], ref["r"]) < before  # e = 0.5: energy is lost, none created
        assert np.max(np.abs(np.asarray(out.state.angular_velocity))) > 1.0  # the tangential spring did spin them
    # the Coulomb cap is never reached: mu = 1e3 and 1e9 give the same elastic Mindlin rebound
    np.testing.assert_allclose(np.asarray(sticky[1e3].state.velocity), np.asarray(sticky[1e9].state.velocity), rtol=0, atol=1e-14)


@pytest.mark.parametrize("restitution", [1e-3, 0.05, 1.0])
def test_restitution_towards_zero_and_one(restitution):
    """e -> 0 is the strongly overdamped end: within 2 % of the impact speed (at e = 1e-3 the spheres are
    still creeping apart at the end of the run, at 1.4 % of the impact speed whatever dt: LIGGGHTS' mapping
    of e to the damping ratio is the linear spring's, which Hertz follows only approximately at tiny e)."""
    got = measure(*impact(restitution=restitution)[:2], separate=restitution > 0.01)
    np.testing.assert_allclose(got["e"], restitution, atol=0.02 if restitution < 0.1 else 1e-4)


def test_dt_above_the_critical_step_stops_with_the_step_and_the_particle():
    system, sim, _ = impact(young=1e7)
    with pytest.raises(ValueError, match="stable"):
        jd.init(system.replace(dt=system.dt * 200), sim.state)
    fast = system.replace(dt=system.dt * 200)
    sim = jd.init(fast, sim.state, jd.NeighbourSearch.for_particles(sim.state.position, sim.state.radius, brute_force=True), check=False)
    with pytest.raises(jd.SimulationError, match=r"stopped at step \d+ \(particle [01]\)") as err:
        jd.run(fast, sim, 100)
    assert err.value.particle in (0, 1) and 0 < err.value.step <= 100


def test_nan_is_reported_with_its_particle():
    system, sim, _ = impact()
    state = sim.state.replace(position=sim.state.position.at[1, 0].add(1e-2))  # out of range: the NaN stays in particle 1
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius))
    bad = sim.replace(state=sim.state.replace(velocity=sim.state.velocity.at[1, 2].set(jnp.nan)))
    with pytest.raises(jd.SimulationError, match=r"stopped at step 1 \(particle 1\): NaN or inf") as err:
        jd.run(system, bad, 10)
    assert err.value.particle == 1


def test_runaway_spin_is_reported_with_its_step_and_particle():
    """A spin that turns a sphere more than 0.1 rad per step stops the run (the float32 settle defect went unnoticed)."""
    system, sim, _ = impact(friction=0.5)
    state = sim.state.replace(position=sim.state.position.at[1, 0].add(1e-2))  # apart: free spins, no contact
    dt = float(system.dt)
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True))
    slow = sim.replace(state=sim.state.replace(angular_velocity=sim.state.angular_velocity.at[1, 2].set(0.09 / dt)))
    out, _ = jd.run(system, slow, 10)  # 0.09 rad per step: resolved
    np.testing.assert_allclose(np.asarray(out.state.angular_velocity[1, 2]), 0.09 / dt, rtol=1e-12)
    fast = sim.replace(state=sim.state.replace(angular_velocity=sim.state.angular_velocity.at[1, 2].set(0.11 / dt)))
    with pytest.raises(jd.SimulationError, match=r"stopped at step 1 \(particle 1\): a particle turned more than 0.1 rad") as err:
        jd.run(system, fast, 10)
    assert err.value.code & jd.errors.RUNAWAY_SPIN
