"""Rolling and twisting resistance (jaxdem.contact.rolling) against closed forms.

A solid sphere (I = 2/5 m R^2) rolling without slip on a plane under a rolling
torque M = mu_r R m g decelerates at a = M a_c / (I + m a_c^2) (a_c = R - delta
the arm to the contact point; 5/7 mu_r g for a_c = R) and stops at v_0 / a.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_grad_matches_fd, assert_pairs_opposite, spinning_cluster

import jaxdem as jd
from jaxdem import forces
from jaxdem.contact.rolling import ConstantTorque, Jiang, RollingSpring

R, E, NU, RHO, G = 0.01, 1.0e7, 0.3, 2500.0, 9.81
MASS = 4.0 / 3.0 * np.pi * RHO * R**3
ESTAR = E / (2 * (1 - NU**2))  # sphere against a wall of the same material
DELTA = (MASS * G / (4.0 / 3.0 * ESTAR * np.sqrt(R))) ** (2.0 / 3.0)  # static overlap under gravity
DT = 1.0e-4


def _sphere_on_plane(rolling, dim=3, v0=0.0, spin=0.0, mu=0.5, tilt=0.0, twist=0.0):
    """One sphere resting on the plane z = 0 (static overlap), rolling at v0 along x; gravity tilted by ``tilt``."""
    mats = jd.Materials.create(E, NU, RHO, friction=mu, restitution=0.5)
    x = np.zeros((1, dim))
    x[0, -1] = R - DELTA
    v = np.zeros((1, dim))
    v[0, 0] = v0
    w = np.zeros((1, 3 if dim == 3 else 1))
    rate = v0 / (R - DELTA) + spin
    if dim == 3:
        w[0, 1], w[0, 2] = rate, twist
    else:
        w[0, 0] = -rate
    state = jd.State.create(x, R, mats, velocity=v, angular_velocity=w, walls=jd.Planes.create(np.zeros(dim), np.eye(dim)[-1]))
    g = np.zeros(dim)
    g[0], g[-1] = G * np.sin(tilt), -G * np.cos(tilt)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin(), rolling), mats, jnp.asarray(DT), jnp.asarray(g))
    return system, jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True), check=False)


def _deceleration(mu_r):
    arm = R - DELTA
    return mu_r * R * MASS * G * arm / (0.4 * MASS * R**2 + MASS * arm**2)


LAWS = {
    "constant": (ConstantTorque(0.1), 0.1),
    "spring": (RollingSpring(0.1, damping=0.5), 0.1),
    "jiang": (Jiang(0.3, damping=0.5), 0.1),  # mu_r = beta / 3
}


@pytest.mark.parametrize("dim", [3, 2])
@pytest.mark.parametrize("name", list(LAWS))
def test_rolling_sphere_decelerates_and_stops(name, dim):
    law, mu_r = LAWS[name]
    v0 = 0.05
    a = _deceleration(mu_r)
    t_stop = v0 / a
    system, sim = _sphere_on_plane(law, dim, v0=v0)
    _, traj = jd.run(system, sim, 2800, record_every=10, record=["velocity", "angular_velocity"])
    t, v = traj.time, traj["velocity"][:, 0, 0]
    rolling = (t > 0.2 * t_stop) & (t < 0.8 * t_stop)  # after the tangential spring's start-up transient
    slope = np.polyfit(t[rolling], v[rolling], 1)[0]
    assert slope == pytest.approx(-a, rel=2e-4)
    # no slip while rolling: v = w (R - delta)
    w = traj["angular_velocity"][:, 0, 1] if dim == 3 else -traj["angular_velocity"][:, 0, 0]
    np.testing.assert_allclose(v[rolling], w[rolling] * (R - DELTA), rtol=2e-3)
    stopped = t[np.argmax(v < 1e-3 * v0)]
    if name == "constant":  # stops exactly at the closed-form time (then chatters at ~ dt a)
        assert stopped == pytest.approx(t_stop, abs=2e-3 * t_stop + 10 * DT)
        assert np.abs(v[t > 1.1 * t_stop]).max() < 1e-2 * v0
    else:  # plastic rolling to the limit angle, then a damped elastic rock that dies out
        assert t_stop <= stopped < 1.05 * t_stop
        assert np.abs(v[t > 3.5 * t_stop]).max() < 1e-3 * v0


def test_rolling_spring_elastic_rocking_frequency():
    """Inside the plastic limit the sphere rocks on its contact: the slow mode of rolling spring k_r = beta k_n R^2
    and tangential spring k_t = 8 G* a (in series), omega^2 -> k_r / (I + m a^2) for a rigid tangential contact."""
    beta = 0.05
    system, sim = _sphere_on_plane(RollingSpring(0.5, stiffness_ratio=beta), v0=1e-4)
    _, traj = jd.run(system, sim, 2400, record_every=1, record=["angular_velocity"])
    w = traj["angular_velocity"][:, 0, 1]
    crossings = traj.time[1:][np.diff(np.sign(w)) != 0]
    period = 2 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    arm = R - DELTA
    k_n = 2 * ESTAR * np.sqrt(R * DELTA)
    k_t = 8 * E / (4 * (2 - NU) * (1 + NU)) * np.sqrt(R * DELTA)
    k_r = beta * k_n * R**2
    stiffness = np.array([[k_t, -k_t * arm], [-k_t * arm, k_t * arm**2 + k_r]])
    omega = np.sqrt(np.linalg.eigvals(np.linalg.solve(np.diag([MASS, 0.4 * MASS * R**2]), stiffness)).real.min())
    assert len(crossings) >= 8
    assert 2 * np.pi / period == pytest.approx(omega, rel=2e-3)
    assert omega == pytest.approx(np.sqrt(k_r / (0.4 * MASS * R**2 + MASS * arm**2)), rel=0.03)


def _incline_rolling(theta, mu_r):
    """Rolling without slip down an incline against a rolling torque mu_r R N: (g sin a^2 - mu_r g cos R a) / (2/5 R^2 + a^2)."""
    arm = R - DELTA
    return G * (np.sin(theta) * arm**2 - mu_r * np.cos(theta) * R * arm) / (0.4 * R**2 + arm**2)


@pytest.mark.parametrize("tan_theta, moves", [(0.08, False), (0.2, True)])
def test_incline_rest_versus_rolling(tan_theta, moves):
    """With a rolling spring mu_r = 0.1 the sphere holds for tan(theta) < mu_r (after an elastic wind-up
    theta_r = m g sin(theta) a / k_r), else rolls at 5/7 g (sin - mu_r cos)."""
    theta = np.arctan(tan_theta)
    system, sim = _sphere_on_plane(RollingSpring(0.1, damping=0.5), tilt=theta)
    sim, traj = jd.run(system, sim, 1500, record_every=10, record=["velocity", "position"])
    v = traj["velocity"][:, 0, 0]
    if not moves:
        # static equilibrium: the rolling spring carries the moment of gravity about the contact point
        # (the sudden load overshoots into plastic rolling at first, so the position itself is path-dependent)
        k_r = 2.25 * 0.1**2 * 2 * ESTAR * np.sqrt(R * DELTA * np.cos(theta) ** (2 / 3)) * R**2
        arm = R - DELTA
        assert -float(jd.wall_slot_history(sim)[0, 0, 3]) == pytest.approx(MASS * G * np.sin(theta) * arm / k_r, rel=2e-3)
        assert np.abs(v[-10:]).max() < 1e-4
        assert 0 < traj["position"][-1, 0, 0] < 0.01 * R
        return
    late = traj.time > 0.03
    assert np.polyfit(traj.time[late], v[late], 1)[0] == pytest.approx(_incline_rolling(theta, 0.1), rel=2e-3)


@pytest.mark.parametrize("mu_r", [0.0, 0.05])
@pytest.mark.parametrize("side", [+1, -1])
def test_incline_rolling_versus_sliding_threshold(mu_r, side):
    """Rolls without slip iff tan(theta) <= 3.5 mu - 2.5 mu_r (solid sphere); else slides at g (sin - mu cos)."""
    theta = np.arctan(0.5)
    mu_crit = (np.tan(theta) + 2.5 * mu_r) / 3.5
    mu = mu_crit * (1 + 0.08 * side)
    law = ConstantTorque(mu_r) if mu_r else None
    system, sim = _sphere_on_plane(law, mu=mu, tilt=theta)
    _, traj = jd.run(system, sim, 1000, record_every=10, record=["velocity", "angular_velocity"])
    late = traj.time > 0.02
    v, w = traj["velocity"][late, 0, 0], traj["angular_velocity"][late, 0, 1]
    slope = np.polyfit(traj.time[late], v, 1)[0]
    slip = v - w * (R - DELTA)
    if side > 0:  # rolls
        assert np.abs(slip).max() < 1e-3 * np.abs(v).max()
        assert slope == pytest.approx(_incline_rolling(theta, mu_r), rel=2e-3)
    else:  # slides: the slip velocity grows
        assert slip[-1] > 0.1 * v[-1]
        assert slope == pytest.approx(G * (np.sin(theta) - mu * np.cos(theta)), rel=2e-3)


def test_twisting_constant_torque_stops_spin():
    """A sphere spinning about the plane's normal stops at t = I w_0 / (mu_w R m g); rolling friction alone does not stop it."""
    w0, mu_w = 5.0, 0.2
    t_stop = 0.4 * MASS * R**2 * w0 / (mu_w * R * MASS * G)
    system, sim = _sphere_on_plane(ConstantTorque(0.1, twisting_friction=mu_w), twist=w0)
    _, traj = jd.run(system, sim, 1500, record_every=5, record=["angular_velocity"])
    wz = traj["angular_velocity"][:, 0, 2]
    early = (traj.time > 0.2 * t_stop) & (traj.time < 0.8 * t_stop)
    assert np.polyfit(traj.time[early], wz[early], 1)[0] == pytest.approx(-w0 / t_stop, rel=1e-3)
    system, sim = _sphere_on_plane(ConstantTorque(0.1), twist=w0)
    sim, _ = jd.run(system, sim, 500)
    assert float(sim.state.angular_velocity[0, 2]) == pytest.approx(w0, rel=1e-9)


def test_twisting_spring_holds_and_limits():
    """The twist spring: elastic (k_r theta_w) below mu_w R F_n, capped there above."""
    system, sim = _sphere_on_plane(RollingSpring(0.1, stiffness_ratio=0.05, twisting_friction=0.05), twist=20.0)
    sim, traj = jd.run(system, sim, 400, record_every=1, record=["torque"])
    tz = traj["torque"][:, 0, 2]
    assert np.abs(tz).max() == pytest.approx(0.05 * R * MASS * G, rel=1e-3)


@pytest.mark.parametrize("dim, damping, polydispersity", [(2, 0.0, 1.0), (3, 0.0, 1.0), (2, 0.3, 1.5), (3, 0.3, 1.5)])
def test_rolling_torques_conserve_angular_momentum(dim, damping, polydispersity):
    """Rolling torques are pure couples: pair by pair opposite, total angular momentum conserved -- the rolling
    dashpot too, between unequal spheres (its inertia I_r is the pair's, not each row's 7/5 m* a_i^2, which
    broke the balance by 2.6 % of a pair's torque at polydispersity 1.5)."""
    law = RollingSpring(0.2, damping=damping, twisting_friction=0.1) if dim == 3 else RollingSpring(0.2, damping=damping)
    system, sim0, sim = spinning_cluster(jd.ContactModel(jd.Hertz(), jd.Mindlin(), law), dim, steps=200, polydispersity=polydispersity)

    def momentum(s):
        p, v = np.asarray(s.position), np.asarray(s.velocity)
        m = np.asarray(s.mass)[:, None]
        orbital = np.cross(p, m * v) if dim == 3 else (p[:, 0] * m[:, 0] * v[:, 1] - p[:, 1] * m[:, 0] * v[:, 0])[:, None]
        return (orbital + np.asarray(s.inertia)[:, None] * np.asarray(s.angular_velocity)).sum(0)

    pc = forces.particle_contacts(system, sim.state, sim.neighbours.idx, sim.history, system.dt)
    assert_pairs_opposite(pc.rolling_torque, sim.neighbours.idx)
    scale = np.abs(np.asarray(sim.state.inertia)[:, None] * np.asarray(sim.state.angular_velocity)).sum()
    np.testing.assert_allclose(momentum(sim.state), momentum(sim0.state), atol=1e-10 * scale)


GRAD_CASES = {
    "constant.friction": (lambda p: ConstantTorque(p), 0.1),
    "constant.twisting": (lambda p: ConstantTorque(0.1, twisting_friction=p), 0.2),
    "spring.friction": (lambda p: RollingSpring(p, stiffness_ratio=0.05, damping=0.3), 0.1),
    "spring.stiffness_ratio": (lambda p: RollingSpring(0.5, stiffness_ratio=p, damping=0.3), 0.05),
    "spring.damping": (lambda p: RollingSpring(0.5, stiffness_ratio=0.05, damping=p), 0.3),
    "spring.twisting": (lambda p: RollingSpring(0.1, twisting_friction=p), 0.05),
    "jiang.shape_factor": (lambda p: Jiang(p, damping=0.3), 0.3),
}


@pytest.mark.parametrize("name", list(GRAD_CASES))
def test_gradient_matches_finite_differences(name):
    make, p0 = GRAD_CASES[name]
    system, sim = _sphere_on_plane(make(p0), v0=0.05, twist=5.0, spin=0.5)

    def final(p):
        s = jd.rollout(system.replace(model=system.model.replace(rolling=make(p))), sim, 150)
        return jnp.sum(s.state.position[0] * 1e3) + jnp.sum(s.state.angular_velocity[0])

    assert_grad_matches_fd(final, p0)


def test_bad_parameters_and_energy_tracking_raise():
    system, sim = _sphere_on_plane(RollingSpring(0.1))
    bad = system.replace(model=system.model.replace(rolling=RollingSpring(-0.1)))
    with pytest.raises(ValueError, match="RollingSpring.friction must be finite and >= 0"):
        jd.init(bad, sim.state)
    with pytest.raises(ValueError, match="track_energy=True is not supported yet"):
        jd.init(system.replace(track_energy=True), sim.state, check=False)
