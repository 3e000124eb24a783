"""The two tangential conventions (jaxdem.contact.tangential): jaxdem's capped dashpot and LIGGGHTS' step.

``Mindlin(convention="liggghts")`` is checked step for step against a NumPy
transcription of LIGGGHTS-PUBLIC's ``tangential history``
(src/tangential_model_history.h: xi += v_t dt, projected; slip -> spring scaled to
mu |F_n|, xi = -F_t/k_t, no dashpot; stick -> spring + dashpot, uncapped) on an
oblique Hertz-Mindlin sphere-wall impact, with jaxdem's geometry (arm s = R - delta)
and velocity Verlet (forces at the half-step velocity).
"""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd

R, E, NU, RHO, MU, E_REST = 0.01, 7e10, 0.3, 2600.0, 0.3, 0.5
FRACTION, STEPS = 0.005, 300  # dt = t_c / 200, 1.5 t_c


def _jaxdem(convention, angle):
    vn, vt = np.cos(np.deg2rad(angle)), np.sin(np.deg2rad(angle))
    mats = jd.Materials.create(E, NU, RHO, friction=MU, restitution=E_REST)
    x = np.array([[0.0, 0.0, R]])
    state = jd.State.create(x, R, mats, velocity=np.array([[vt, 0.0, -vn]]), walls=jd.Planes.create(np.zeros(3), np.eye(3)[-1]))
    m = float(state.mass[0])
    dt = FRACTION * float(jd.hertz_contact_time(m, R, E / (2 * (1 - NU**2)), vn))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin(convention=convention)), mats, jnp.asarray(dt))
    sim, _ = jd.run(system, jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True)), STEPS)
    return np.asarray(sim.state.velocity[0]), np.asarray(sim.state.angular_velocity[0]), m, dt


def _liggghts(angle, m, dt):
    """The impact with LIGGGHTS' Hertz normal law and tangential history, transcribed."""
    inertia = 0.4 * m * R**2
    e_star, g_star = E / (2 * (1 - NU**2)), E / (4 * (2 - NU) * (1 + NU))
    beta = np.log(E_REST) / np.sqrt(np.log(E_REST) ** 2 + np.pi**2)
    x, v = np.array([0.0, 0.0, R]), np.array([np.sin(np.deg2rad(angle)), 0.0, -np.cos(np.deg2rad(angle))])
    w, shear, n = np.zeros(3), np.zeros(3), np.array([0.0, 0.0, -1.0])

    def forces(x, v, w, shear):
        delta = R - x[2]
        if delta <= 0:
            return np.zeros(3), np.zeros(3), np.zeros(3)  # surfacesClose: the history is zeroed
        vr = v + np.cross(w, x[2] * n)  # the contact point at the arm s = R - delta
        vt = vr - (vr @ n) * n
        sn, kt = 2 * e_star * np.sqrt(R * delta), 8 * g_star * np.sqrt(R * delta)
        fn = 4 / 3 * e_star * np.sqrt(R) * delta**1.5 - 2 * np.sqrt(5 / 6) * beta * np.sqrt(sn * m) * (vr @ n)  # beta < 0, vr.n > 0 approaching
        gammat = -2 * np.sqrt(5 / 6) * beta * np.sqrt(kt * m)
        shear = shear + vt * dt
        shear = shear - (shear @ n) * n
        ft = -kt * shear
        if kt * np.linalg.norm(shear) > MU * abs(fn):
            ft = ft * MU * abs(fn) / (kt * np.linalg.norm(shear))
            shear = -ft / kt
        else:
            ft = ft - gammat * vt
        return -fn * n + ft, x[2] * np.cross(n, ft), shear

    f, t = np.zeros(3), np.zeros(3)
    for _ in range(STEPS):
        v, w = v + 0.5 * dt * f / m, w + 0.5 * dt * t / inertia
        x = x + dt * v
        f, t, shear = forces(x, v, w, shear)
        v, w = v + 0.5 * dt * f / m, w + 0.5 * dt * t / inertia
    return v, w


@pytest.mark.parametrize("angle", [20.0, 45.0, 60.0])
def test_the_liggghts_convention_is_liggghts_step_for_step(angle):
    v, w, m, dt = _jaxdem("liggghts", angle)
    v_ref, w_ref = _liggghts(angle, m, dt)
    np.testing.assert_allclose(v, v_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(w, w_ref, rtol=1e-9, atol=1e-9)


def test_the_conventions_differ_where_the_dashpot_meets_the_cap():
    """Measured (docs/design.md): the rebound spin differs by 0.01 % at 10 deg, -0.4 % at 20, -2.7 % at 30,
    -3.7 % at 45 and +4.6 % at 60 deg (LIGGGHTS' against jaxdem's); here the 45 deg case, and the default."""
    _, capped, _, _ = _jaxdem("capped", 45.0)
    _, liggghts, _, _ = _jaxdem("liggghts", 45.0)
    assert liggghts[1] / capped[1] - 1 == pytest.approx(-0.0373, abs=0.002)
    assert jd.Mindlin().convention == "capped"
    with pytest.raises(ValueError, match=r"Mindlin.convention must be one of \('capped', 'liggghts'\)"):
        jd.Mindlin(convention="lammps")
