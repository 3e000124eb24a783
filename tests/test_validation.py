"""Bad input gets a clear error naming the parameter; runtime failures name the step."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from helpers import two_sphere_impact


def _mats(**kw):
    args = dict(young=1e7, poisson=0.3, density=2500.0, friction=0.5, restitution=0.5)
    args.update(kw)
    return jd.Materials.create(**args)


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(young=0.0), r"Materials.young must be > 0"),
        (dict(young=-5.0), r"Materials.young must be > 0"),
        (dict(poisson=0.5), r"Materials.poisson must be in \(-1, 0.5\)"),
        (dict(poisson=-1.0), r"Materials.poisson must be in \(-1, 0.5\)"),
        (dict(friction=-0.1), r"Materials.friction must be finite and >= 0"),
        (dict(restitution=0.0), r"Materials.restitution must be in \(0, 1\]"),
        (dict(restitution=1.2), r"Materials.restitution must be in \(0, 1\]"),
        (dict(density=0.0), r"Materials.density must be finite and > 0"),
    ],
)
def test_bad_material(kw, match):
    with pytest.raises(ValueError, match=match):
        _mats(**kw)


def test_rigid_wall_material_is_allowed():
    mats = jd.Materials.create([1e7, np.inf], [0.3, 0.3], [2500.0, 1.0])
    pm = mats.pair(0, 1)
    np.testing.assert_allclose(pm.young, 1e7 / (1 - 0.3**2))


@pytest.mark.parametrize("radius,match", [(0.0, "radius must be finite and > 0"), (-1e-3, "radius must be finite and > 0"), (np.nan, "radius")])
def test_bad_radius(radius, match):
    with pytest.raises(ValueError, match=match):
        jd.State.create(np.zeros((2, 3)) + [[0, 0, 0], [1, 0, 0]], [1e-3, radius], _mats())


def test_nan_in_state_and_bad_mass():
    with pytest.raises(ValueError, match=r"State.position must be finite"):
        jd.State.create([[0.0, np.nan, 0.0]], 1e-3, _mats())
    with pytest.raises(ValueError, match=r"State.velocity must be finite"):
        jd.State.create([[0.0, 0.0, 0.0]], 1e-3, _mats(), velocity=[[np.inf, 0, 0]])
    state = jd.State.create([[0.0, 0.0, 0.0]], 1e-3, _mats())
    with pytest.raises(ValueError, match=r"State.mass must be finite and > 0"):
        state.replace(mass=-state.mass).validate()
    with pytest.raises(ValueError, match=r"material must be an index in \[0, 1\)"):
        jd.State.create([[0.0, 0.0, 0.0]], 1e-3, _mats(), material=3)


def test_dt_above_the_stable_limit_is_refused_with_the_limit():
    system, state, search, ref = two_sphere_impact(0.2)
    limit = jd.stable_step(system, state)
    with pytest.raises(ValueError, match=r"dt = .* is above the stable limit .* s"):
        jd.init(system.replace(dt=jnp.asarray(1.01 * limit)), state, search)
    with pytest.raises(ValueError, match=r"dt must be finite and > 0"):
        jd.init(system.replace(dt=jnp.asarray(-1.0)), state, search)
    jd.init(system.replace(dt=jnp.asarray(0.5 * limit)), state, search)  # accepted


def test_the_stable_limit_is_where_verlet_becomes_unstable():
    """A sphere resting on a floor on a linear spring (gravity keeps it in contact):
    just below 2 sqrt(m/k) the oscillation stays bounded, just above it grows."""
    k, r = 1e3, 1e-3
    mats = _mats(restitution=1.0)
    state = jd.State.create([[0.0, 0.0, r]], r, mats, walls=jd.Planes.create([0, 0, 0], [0, 0, 1]))
    m = float(state.mass[0])
    delta_eq = m * 9.81 / k
    state = state.replace(position=state.position.at[0, 2].set(r - 1.5 * delta_eq))
    system = jd.System(jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(k))), mats, jnp.asarray(1e-6), jnp.asarray([0, 0, -9.81]))
    crit = float(jd.critical_step(m, k))
    np.testing.assert_allclose(jd.stable_step(system, state), crit)
    growth = {}
    for f in (0.95, 1.05):
        sys_f = system.replace(dt=jnp.asarray(f * crit))
        sim = jd.init(sys_f, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)
        try:
            _, traj = jd.run(sys_f, sim, 400, record_every=10, record=("position",))
            amplitude = np.abs(traj["position"][:, 0, 2] - (r - delta_eq))
            growth[f] = float(amplitude.max() / (0.5 * delta_eq))
        except jd.SimulationError:
            growth[f] = np.inf
    assert growth[0.95] < 5 and growth[1.05] > 100


def _resting_sphere(model, k, spin=0.0, slip=0.0):
    """A sphere on a floor at its equilibrium overlap (gravity), with a small spin or sliding speed."""
    mats = _mats(friction=10.0, restitution=1.0)
    r = 1e-3
    state = jd.State.create([[0.0, 0.0, r]], r, mats, walls=jd.Planes.create([0, 0, 0], [0, 0, 1]))
    m = float(state.mass[0])
    state = state.replace(position=state.position.at[0, 2].set(r - m * 9.81 / k), velocity=state.velocity.at[0, 0].set(slip),
                          angular_velocity=state.angular_velocity.at[0, 1].set(spin))
    return jd.System(model, mats, jnp.asarray(1e-6), jnp.asarray([0, 0, -9.81])), state, m


def _spin_growth(system, state, dt, scale):
    """Largest |spin| over 400 steps (every step: an unstable mode alternates in sign), over ``scale``, and the
    error bits the steps set (a rollout, which does not stop at them: the growth is measured past the alarm)."""
    system = system.replace(dt=jnp.asarray(dt))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)

    def body(s, _):
        s = jd.step(system, s)
        return s, s.state.angular_velocity[0, 1]

    end, spin = jax.lax.scan(body, sim, None, length=400)
    return float(np.nanmax(np.abs(np.asarray(spin))) / scale), int(end.error)


@pytest.mark.parametrize("spring", ["tangential", "rolling"])
def test_the_stable_limit_includes_the_tangential_and_rolling_springs(spring):
    """A sticking linear tangential spring moves the centre and spins the sphere: omega^2 = k_t (1/m + R^2/I)
    = 3.5 k_t / m; a rolling spring k_r = beta k_n R^2 rocks the spin alone: omega^2 = k_r / I. Both are
    stiffer than the normal spring here, so they set stable_step, and Verlet turns unstable just above it."""
    k = 1e3
    normal = jd.LinearSpringDashpot(stiffness=jnp.asarray(k))
    if spring == "tangential":
        model, kick = jd.ContactModel(normal, jd.LinearCoulomb(stiffness_ratio=jnp.asarray(1.0))), dict(slip=1e-4)
    else:
        model, kick = jd.ContactModel(normal, None, jd.RollingSpring(friction=jnp.asarray(10.0), stiffness_ratio=jnp.asarray(4.0))), dict(spin=0.1)
    system, state, m = _resting_sphere(model, k, **kick)
    inertia = float(state.inertia[0])
    expected = 2 * np.sqrt(m / (3.5 * k)) if spring == "tangential" else 2 * np.sqrt(inertia / (4.0 * k * 1e-3**2))
    limit = jd.stable_step(system, state)
    np.testing.assert_allclose(limit, expected, rtol=1e-12)
    assert limit < 0.6 * float(jd.critical_step(m, k))  # below the normal spring's limit
    growth, code = _spin_growth(system, state, 0.95 * limit, 0.1)
    assert growth < 1.5 and code == 0
    growth, code = _spin_growth(system, state, 1.05 * limit, 0.1)
    assert growth > 5
    if spring == "tangential":  # the runner's alarm counts the sticking spring (arm R - delta: its limit is a little higher)
        assert code & jd.errors.UNSTABLE_STEP
    with pytest.raises(ValueError, match=type(model.laws[-1]).__name__ + r": 2 sqrt"):
        jd.init(system.replace(dt=jnp.asarray(1.01 * limit)), state)


@pytest.mark.parametrize("restitution", [1.0, 0.5])
def test_the_stable_limit_includes_the_mindlin_spring(restitution):
    """A sphere pressed onto a floor to the reference overlap delta = 0.1 R (where stable_step takes the Hertz and
    Mindlin stiffnesses), sticking (mu = 10), with a small sliding speed: the Mindlin spring k_t = 8 G* sqrt(R delta)
    on m_t (its dashpot 2 sqrt(5/6) |beta| sqrt(k_t m) at gamma_t / (2 sqrt(k_t m_t))) sets the limit, ~0.5x the
    normal one, and Verlet turns unstable just above the mode's exact limit (left out before the twenty-third
    session: dt up to the normal limit passed). stable_step takes m_t = m/3.5 (lever arm R); the wall contact's arm
    is R - delta, so the mode's own limit is 7.6 % higher here: stable_step is on the safe side of it."""
    mats = _mats(friction=10.0, restitution=restitution)
    r = 1e-3
    state = jd.State.create([[0.0, 0.0, r]], r, mats, walls=jd.Planes.create([0, 0, 0], [0, 0, 1]))
    pm = mats.pair(0, 0)
    delta = 0.1 * r
    load = 4.0 / 3.0 * float(pm.young) * np.sqrt(r) * delta**1.5
    state = state.replace(position=state.position.at[0, 2].set(r - delta), velocity=state.velocity.at[0, 0].set(1e-4))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1e-6), applied_force=jnp.asarray([[0.0, 0.0, -load]]))
    m, inertia = float(state.mass[0]), float(state.inertia[0])
    k_t = 8.0 * float(pm.shear) * np.sqrt(r * delta)
    log_e = np.log(restitution)
    gamma_t = 2 * np.sqrt(5 / 6) * abs(log_e) / np.sqrt(log_e**2 + np.pi**2) * np.sqrt(k_t * m)

    def crit(m_t):
        zeta_t = gamma_t / (2 * np.sqrt(k_t * m_t))
        return 2 * np.sqrt(m_t / k_t) * (np.sqrt(1 + zeta_t**2) - zeta_t)

    limit = jd.stable_step(system, state)
    np.testing.assert_allclose(limit, crit(m / 3.5), rtol=1e-12)
    assert jd.timestep.limiting_spring(system, state)[1].startswith("Mindlin: 2 sqrt(m_t/k_t)")
    exact = crit(1.0 / (1.0 / m + (r - delta) ** 2 / inertia))
    assert limit < exact < 0.7 * float(jd.critical_step(m, 2.0 * float(pm.young) * np.sqrt(r * delta)))  # below the normal limit
    scale = 1e-4 / r  # the spin a rolling sphere at the kick speed would have
    growth, code = _spin_growth(system, state, 0.95 * exact, scale)
    assert growth < 1.5 and code == 0
    growth, code = _spin_growth(system, state, 1.05 * exact, scale)
    assert growth > 5
    assert code & jd.errors.UNSTABLE_STEP  # the runner's alarm counts the sticking spring and its dashpot
    with pytest.raises(ValueError, match=r"Mindlin: 2 sqrt\(m_t/k_t\)"):
        jd.init(system.replace(dt=jnp.asarray(1.01 * limit)), state)


def _pressed(geometry, friction, slip, restitution=1.0, tangential=None):
    """Hertz-Mindlin contact(s) held at delta = 0.1 R by applied forces, with a tangential speed ``slip``: a sphere
    on a floor, or two spheres pressed together (arms R - delta / 2). Returns the system, the state and the
    sticking spring's exact limit 2 sqrt(m_t / k_t)(sqrt(1 + zeta_t^2) - zeta_t), its dashpot
    gamma_t = 2 sqrt(5/6) |beta| sqrt(k_t m*) at zeta_t = gamma_t / (2 sqrt(k_t m_t)), and the normal spring's."""
    mats = _mats(friction=friction, restitution=restitution)
    r, delta = 1e-3, 1e-4
    pm = mats.pair(0, 0)
    if geometry == "wall":
        state = jd.State.create([[0.0, 0.0, r - delta]], r, mats, walls=jd.Planes.create([0, 0, 0], [0, 0, 1]))
        r_eff, arm, bodies, axis = r, r - delta, 1, 2
    else:
        state = jd.State.create([[0.0, 0.0, 0.0], [2 * r - delta, 0.0, 0.0]], r, mats)
        r_eff, arm, bodies, axis = r / 2, r - delta / 2, 2, 0
    load = 4.0 / 3.0 * float(pm.young) * np.sqrt(r_eff) * delta**1.5
    force = np.zeros((bodies, 3))
    force[0, axis] = -load if geometry == "wall" else load  # onto the floor, or towards the other sphere
    if bodies == 2:
        force[1, axis] = -load
    velocity = np.zeros((bodies, 3))
    velocity[0, 1] = slip
    state = state.replace(velocity=jnp.asarray(velocity))
    tangential = jd.Mindlin() if tangential is None else tangential
    system = jd.System(jd.ContactModel(jd.Hertz(), tangential), mats, jnp.asarray(1e-6), applied_force=jnp.asarray(force))
    m, inertia = float(state.mass[0]), float(state.inertia[0])
    m_eff, m_t = m / bodies, 1.0 / (bodies * (1.0 / m + arm**2 / inertia))
    k_t, k_n = 8.0 * float(pm.shear) * np.sqrt(r_eff * delta), 2.0 * float(pm.young) * np.sqrt(r_eff * delta)
    beta = abs(np.log(restitution)) / np.sqrt(np.log(restitution) ** 2 + np.pi**2)
    damped = isinstance(tangential, jd.Mindlin) and tangential.damped  # Mindlin-Deresiewicz has no dashpot
    zeta_t = 2 * np.sqrt(5 / 6) * beta * np.sqrt(k_t * m_eff) / (2 * np.sqrt(k_t * m_t)) if damped else 0.0
    zeta_n = np.sqrt(5 / 6) * beta  # Hertz: gamma_n = 2 sqrt(5/6) |beta| sqrt(k_n m*)
    return system, state, float(jd.critical_step(m_t, k_t, zeta_t)), float(jd.critical_step(m_eff, k_n, zeta_n))


@pytest.mark.parametrize("geometry,search,restitution,law", [
    ("wall", "cells", 1.0, "mindlin"), ("pair", "cells", 1.0, "mindlin"), ("wall", "brute", 1.0, "mindlin"),
    ("pair", "brute", 1.0, "mindlin"), ("wall", "cells", 0.5, "mindlin"), ("pair", "cells", 0.5, "mindlin"),
    ("wall", "cells", 1.0, "md"), ("pair", "brute", 1.0, "md")])
def test_the_runner_stops_a_sticking_spring_above_its_critical_step(geometry, search, restitution, law):
    """The runtime stable-step alarm counts the sticking tangential spring and its dashpot, not only the normal
    spring: a Mindlin contact held at delta = 0.1 R, sticking, runs at 0.99 of its spring's exact limit
    (2/omega)(sqrt(1+zeta_t^2)-zeta_t) (1/m_t with both centres and both spins, arms from the overlap) and is
    stopped with UNSTABLE_STEP, naming the particle, at 1.01 (the normal spring is still below its own limit
    there). The same contact sliding (mu = 0.01, a slip of 10 m/s: friction would take ~200 steps to bring the
    sphere to rolling, when it sticks) has no tangential spring to go unstable and runs.
    Pair table and per-slot paths, pair and wall, without and with dashpots. Mindlin-Deresiewicz in microslip
    (its no-slip slope 8 G* a, no tangential dashpot) and in gross slip the same way."""
    tangential = jd.MindlinDeresiewicz() if law == "md" else jd.Mindlin()
    system, state, limit, normal_limit = _pressed(geometry, 10.0, 1e-4, restitution, tangential)
    assert 1.01 * limit < 0.75 * normal_limit

    def run(system, state, dt):
        system = system.replace(dt=jnp.asarray(dt))
        search_ = jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=search == "brute")
        sim = jd.init(system, state, search_, check=False)
        assert (getattr(sim.neighbours, "pairs", None) is None) == (search == "brute")  # per-slot path, or the pair and wall tables
        return jd.run(system, sim, 40, record_every=1, record=("velocity",))

    _, traj = run(system, state, 0.99 * limit)
    assert np.all(np.isfinite(traj["velocity"]))
    with pytest.raises(jd.SimulationError) as err:
        run(system, state, 1.01 * limit)
    assert err.value.code & jd.errors.UNSTABLE_STEP and err.value.step == 1 and err.value.particle == 0
    sliding, state_s, *_ = _pressed(geometry, 0.01, 10.0, restitution, tangential)
    _, traj = run(sliding, state_s, 1.01 * limit)
    assert traj["velocity"][-1, 0, 1] > 8.0  # still sliding (it would roll at ~ 5/7 of 10 m/s)


@pytest.mark.parametrize("damping", [0.3, 0.5])
def test_the_rolling_limit_counts_its_dashpot_on_the_spin_mode(damping):
    """The rolling dashpot 2 zeta_r sqrt(k_r I_r) is sized on the rolling inertia I_r = I + m R^2 = 3.5 I, so it
    damps the spin mode (inertia I) at zeta_r sqrt(3.5): the limit is 2 sqrt(I/k_r)(sqrt(1+zeta^2)-zeta) with that
    zeta (taken with zeta_r alone it was 1.27-1.43x too large, and a sphere went unstable below it)."""
    k = 1e3
    law = jd.RollingSpring(friction=jnp.asarray(10.0), stiffness_ratio=jnp.asarray(4.0), damping=jnp.asarray(damping))
    system, state, m = _resting_sphere(jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(k)), None, law), k, spin=0.1)
    inertia, zeta = float(state.inertia[0]), damping * np.sqrt(3.5)
    limit = jd.stable_step(system, state)
    np.testing.assert_allclose(limit, 2 * np.sqrt(inertia / (4.0 * k * 1e-3**2)) * (np.sqrt(1 + zeta**2) - zeta), rtol=1e-12)
    assert _spin_growth(system, state, 0.95 * limit, 0.1)[0] < 1.5
    assert _spin_growth(system, state, 1.15 * limit, 0.1)[0] > 5


def test_the_stable_limit_includes_the_bond_springs():
    """Two bonded spheres: the bond's axial spring, in parallel with the contact spring, on m*; its shear
    spring (moving both centres and both spins) on m_t = m* / 3.5."""
    from jaxdem import bonds as jb

    k, kb = 1e3, 1e5
    mats = _mats()
    state = jd.State.create([[0.0, 0.0, 0.0], [2e-3, 0.0, 0.0]], 1e-3, mats)
    law = jb.ContactBond(jnp.asarray(kb), jnp.asarray(0.1 * kb), jnp.asarray(1.0), jnp.asarray(1.0))
    system = jd.System(jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(k)), jd.LinearCoulomb()), mats, jnp.asarray(1e-6), bonds=law)
    bonds = jb.BondState.create([[0, 1]], 3)
    m_eff = float(state.mass[0]) / 2
    limit = jd.stable_step(system, state, bonds)
    np.testing.assert_allclose(limit, 2 * np.sqrt(m_eff / (kb + k)), rtol=1e-12)
    assert limit < jd.stable_step(system.replace(bonds=None), state)
    stiff_shear = system.replace(bonds=law.replace(shear_stiffness=jnp.asarray(kb)))
    np.testing.assert_allclose(jd.stable_step(stiff_shear, state, bonds), 2 * np.sqrt(m_eff / (3.5 * kb)), rtol=1e-12)
    with pytest.raises(ValueError, match=r"ContactBond: the stiffest bond spring"):
        jd.init(system.replace(dt=jnp.asarray(1.01 * limit)), state, bonds=bonds)
    jd.init(system.replace(dt=jnp.asarray(0.5 * limit)), state, bonds=bonds)


def test_initial_overlaps_are_reported(caplog):
    mats = _mats()
    state = jd.State.create([[0, 0, 0], [1.9e-3, 0, 0], [10e-3, 0, 0]], 1e-3, mats)
    assert jd.overlaps(state) == (1, pytest.approx(0.1))
    system = jd.System(jd.ContactModel(jd.Hertz()), mats, jnp.asarray(1e-6))
    with caplog.at_level(logging.WARNING, logger="jaxdem"):
        jd.init(system, state)
    assert "1 overlapping pairs; largest overlap delta/R = 0.1" in caplog.text


def test_runaway_run_stops_with_the_step_and_keeps_completed_records():
    """A far too soft contact at high speed: overlap beyond R/2 is caught, not a silent NaN."""
    mats = _mats(young=1e3)
    state = jd.State.create([[0, 0, 0], [2.0e-3, 0, 0]], 1e-3, mats, velocity=[[5.0, 0, 0], [-5.0, 0, 0]])
    system = jd.System(jd.ContactModel(jd.Hertz()), mats, jnp.asarray(1e-6))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True))
    with pytest.raises(jd.SimulationError, match=r"stopped at step \d+ \(particle [01]\): an overlap exceeded half") as err:
        jd.run(system, sim, 1000, record_every=10, record=("position",))
    step = err.value.step
    assert 50 < step < 500  # delta = R/2 is reached after about 100 steps at 10 m/s
    assert len(err.value.trajectory.step) == (step - 1) // 100 * 10


def test_nan_in_the_run_is_detected():
    system, state, search, _ = two_sphere_impact(0.2)
    sim = jd.init(system, state, search)
    bad = sim.replace(state=sim.state.replace(velocity=sim.state.velocity.at[0, 0].set(jnp.nan)))
    with pytest.raises(jd.SimulationError, match="NaN or inf"):
        jd.run(system, bad, 10)


def test_bad_run_arguments():
    system, state, search, _ = two_sphere_impact(0.2)
    sim = jd.init(system, state, search)
    with pytest.raises(ValueError, match="record: unknown field"):
        jd.run(system, sim, 10, record=("positions",))
    with pytest.raises(ValueError, match="must be a multiple of record_every"):
        jd.run(system, sim, 10, record_every=3)


def test_recommended_step_is_a_fraction_of_the_rayleigh_step_kept_below_the_springs_limits():
    """Hertz: fraction t_R, at most half a contact's own springs' limit (normal, sticking tangential) and fraction of
    a rolling or bond spring's limit (a first version put a stiff rolling spring's scene at half its limit)."""
    r = 1e-3
    t_r = float(jd.rayleigh_step(r, 2500.0, 1e7, 0.3))
    pair = jd.State.create([[0.0, 0.0, r], [2.5 * r, 0.0, r]], r, _mats())
    hertz_mindlin = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), _mats(), jnp.asarray(1e-6))
    assert jd.stable_step(hertz_mindlin, pair) > 0.4 * t_r
    np.testing.assert_allclose(jd.recommended_step(hertz_mindlin, pair), 0.2 * t_r, rtol=1e-12)
    stiff_rolling = hertz_mindlin.replace(model=jd.ContactModel(jd.Hertz(), jd.Mindlin(), jd.RollingSpring(
        friction=jnp.asarray(0.5), stiffness_ratio=jnp.asarray(20.0))))
    assert jd.stable_step(stiff_rolling, pair) < 0.4 * t_r  # the rolling spring sets it
    np.testing.assert_allclose(jd.recommended_step(stiff_rolling, pair), 0.2 * jd.stable_step(stiff_rolling, pair), rtol=1e-12)
    rigid_wall = jd.Materials.create([1e7, np.inf], 0.3, 2500.0, friction=0.5, restitution=0.3)
    on_wall = jd.State.create([[0.0, 0.0, r]], r, rigid_wall, walls=jd.Planes.create([0, 0, 0], [0, 0, 1], material=1))
    system = hertz_mindlin.replace(materials=rigid_wall)
    assert jd.stable_step(system, on_wall) < 0.4 * t_r  # the sticking Mindlin spring on a rigid wall, strongly damped
    np.testing.assert_allclose(jd.recommended_step(system, on_wall), 0.5 * jd.stable_step(system, on_wall), rtol=1e-12)
