"""Thornton (1997) elasto-plastic normal contact: restitution against the published closed form e(v / v_y)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_grad_matches_fd

import jaxdem as jd

R, E, NU, RHO, P_Y = 0.01, 7.0e10, 0.3, 2600.0, 3.0e8
ESTAR_WALL = E / (2 * (1 - NU**2))  # sphere on a wall of the same material
MASS = 4.0 / 3.0 * np.pi * RHO * R**3


def yield_speed(m_eff, r_eff, e_eff, p_y):
    d_y = (np.pi * p_y / (2 * e_eff)) ** 2 * r_eff
    return np.sqrt(16.0 / 15.0 * e_eff * np.sqrt(r_eff) * d_y**2.5 / m_eff)


def thornton_restitution(v, v_y):
    """Thornton (1997) eq. 28; 1 below the yield speed."""
    x = np.minimum(v_y / v, 1.0)
    e = np.sqrt(6 * np.sqrt(3) / 5) * np.sqrt(1 - x**2 / 6) * (x / (x + 2 * np.sqrt(6 / 5 - x**2 / 5))) ** 0.25
    return np.where(v > v_y, e, 1.0)


def _wall_impact(speed, p_y=P_Y, steps_per_contact=2000):
    mats = jd.Materials.create(E, NU, RHO, friction=0.0, restitution=1.0)
    x = np.array([[0.0, 0.0, R]])
    state = jd.State.create(x, R, mats, velocity=np.array([[0.0, 0.0, -speed]]), walls=jd.Planes.create(np.zeros(3), [0.0, 0.0, 1.0]))
    tc = jd.hertz_contact_time(MASS, R, ESTAR_WALL, speed)
    system = jd.System(jd.ContactModel(jd.Thornton(jnp.asarray(p_y))), mats, jnp.asarray(tc / steps_per_contact))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True))
    return system, sim, int(2.5 * steps_per_contact)


def test_yield_speed_matches_thornton_sphere_wall_formula():
    v_y = yield_speed(MASS, R, ESTAR_WALL, P_Y)
    assert v_y == pytest.approx(1.56 * np.sqrt(P_Y**5 / (ESTAR_WALL**4 * RHO)), rel=1e-3)


@pytest.mark.parametrize("ratio", [0.5, 1.5, 4.0, 10.0, 40.0])
def test_sphere_wall_restitution_follows_thornton(ratio):
    v_y = yield_speed(MASS, R, ESTAR_WALL, P_Y)
    speed = ratio * v_y
    system, sim, n = _wall_impact(speed)
    sim = jax.jit(jd.rollout, static_argnums=2)(system, sim, n)
    e = float(sim.state.velocity[0, 2]) / speed
    assert e == pytest.approx(float(thornton_restitution(speed, v_y)), rel=2e-3)
    if ratio > 1:  # permanent deformation: the contact opened before the overlap closed
        assert float(sim.state.position[0, 2]) > R


def test_two_sphere_restitution_and_history_through_the_neighbour_list():
    """Particle-particle impact (history per neighbour slot, m* = m/2, R* = R/2, E* = E / 2(1 - nu^2))."""
    mats = jd.Materials.create(E, NU, RHO)
    v_y = yield_speed(MASS / 2, R / 2, ESTAR_WALL, P_Y)
    speed = 8.0 * v_y
    x = np.array([[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0]])
    state = jd.State.create(x, R, mats, velocity=np.array([[speed / 2, 0, 0], [-speed / 2, 0, 0]]))
    tc = jd.hertz_contact_time(MASS / 2, R / 2, ESTAR_WALL, speed)
    system = jd.System(jd.ContactModel(jd.Thornton(jnp.asarray(P_Y)), jd.Mindlin()), mats, jnp.asarray(tc / 2000))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, skin=0.05 * R))
    sim, _ = jd.run(system, sim, 5000)
    e = float(sim.state.velocity[1, 0] - sim.state.velocity[0, 0]) / speed
    assert e == pytest.approx(float(thornton_restitution(speed, v_y)), rel=2e-3)
    assert sim.history.shape[-1] == 3 + 1


def test_unloading_curve_is_continuous_and_reloads_elastically():
    """Direct law evaluation: load past yield, unload to zero force at delta_p, reload along the same curve."""
    law = jd.Thornton(jnp.asarray(P_Y))
    mat = jd.Materials.create(E, NU, RHO).pair(0, 0)
    contact = lambda d: jd.contact.Contact(jnp.array([0.0, 0.0, 1.0]), jnp.asarray(d), jnp.zeros(3), jnp.asarray(R - d / 2), jnp.asarray(R / 2),
                                           jnp.asarray(MASS / 2), jnp.asarray(d > 0))
    d_y = float(law.yield_overlap(contact(1e-9), mat))
    path = np.concatenate([np.linspace(1e-9, 5 * d_y, 400), np.linspace(5 * d_y, 1e-9, 400), np.linspace(1e-9, 5 * d_y, 400)])

    def step(h, d):
        c = contact(d)
        return law.next_history(c, mat, h), law(c, mat, h).total

    forces = np.asarray(jax.lax.scan(step, jnp.zeros(1), jnp.asarray(path))[1])
    f_y = 4 / 3 * float(mat.young) * np.sqrt(R / 2) * d_y**1.5
    assert forces[399] == pytest.approx(f_y + np.pi * P_Y * R / 2 * 4 * d_y, rel=1e-9)  # plastic loading line
    assert np.all(np.diff(forces[:400]) > 0) and np.all(np.diff(forces[400:800]) <= 0)
    f_max = forces[399]
    r_p = 4 * float(mat.young) / (3 * f_max) * ((2 * f_max + f_y) / (2 * np.pi * P_Y)) ** 1.5
    d_p = 5 * d_y - (3 * f_max / (4 * float(mat.young) * np.sqrt(r_p))) ** (2 / 3)
    below = path[400:800] < d_p
    assert 0.1 < d_p / (5 * d_y) < 0.9 and below.sum() > 10
    assert forces[400:800][below].max() < 1e-12 * f_max  # permanent overlap: no force below delta_p
    assert forces[400:800][~below].min() > 0
    np.testing.assert_allclose(forces[800:], forces[400:800][::-1], rtol=1e-9, atol=1e-12 * forces.max())  # elastic reloading


def test_gradient_of_rebound_speed_wrt_yield_pressure():
    v_y = yield_speed(MASS, R, ESTAR_WALL, P_Y)
    speed = 5 * v_y
    system, sim, n = _wall_impact(speed, steps_per_contact=400)

    def rebound(p_y):
        s = jd.rollout(system.replace(model=jd.ContactModel(jd.Thornton(p_y))), sim, n)
        return s.state.velocity[0, 2]

    assert assert_grad_matches_fd(rebound, P_Y, rel=1e-4, step=1e-5) > 0  # a harder material rebounds faster


def test_bad_yield_pressure_raises():
    system, sim, _ = _wall_impact(1.0)
    with pytest.raises(ValueError, match="Thornton.yield_pressure must be finite and > 0 Pa"):
        jd.init(system.replace(model=jd.ContactModel(jd.Thornton(jnp.asarray(-1.0)))), sim.state)
