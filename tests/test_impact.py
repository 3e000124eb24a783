"""Normal impacts against Hertz theory and the requested restitution."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from helpers import sphere_wall_impact, two_sphere_impact

# peers' figures (shared/BENCHMARKS.md): two spheres at 0.2 m/s; sphere on a wall at 0.2 m/s
BENCH = {"pair": (8.2791e-5, 5.62627e-6, 48.393), "wall": (9.5102e-5, 6.46289e-6, 84.257)}

# float32 has its own tier: coordinates ~1e-2 m, overlaps ~6e-6 m
TOL = {jnp.float64: dict(theory=1e-3, rebound=1e-6), jnp.float32: dict(theory=1e-2, rebound=1e-3)}


def _impact(kind, dtype, dt_fraction=0.01, restitution=1.0):
    make = two_sphere_impact if kind == "pair" else sphere_wall_impact
    system, state, search, ref = make(0.2, restitution=restitution, dt_fraction=dt_fraction, dtype=dtype)
    sim = jd.init(system, state, search)
    n = int(1.3 / dt_fraction)
    sim, traj = jd.run(system, sim, n, record_every=1, record=("velocity", "contacts"))
    if kind == "pair":
        overlap, force = traj["contact_overlap"][:, 0, 0], traj["contact_normal_force"][:, 0, 0]
        speed_in, speed_out = 0.2, traj["velocity"][-1, 1, 0] - traj["velocity"][-1, 0, 0]
    else:
        overlap, force = traj["wall_overlap"][:, 0, 0], traj["wall_contact_force"][:, 0, 0, -1]  # the floor pushes +z
        speed_in, speed_out = 0.2, traj["velocity"][-1, 0, -1]
    # signed overlap for the end-of-contact time: the gap after separation is negative overlap
    t = np.concatenate([[0.0], traj.time])
    return ref, t, np.concatenate([[0.0], overlap]), np.concatenate([[0.0], force]), speed_in, speed_out, traj


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("kind", ["pair", "wall"])
def test_elastic_impact_matches_hertz(kind, dtype):
    ref, t, overlap, force, v_in, v_out, traj = _impact(kind, dtype)
    tc, dmax, fmax = (
        jd.hertz_contact_time(ref["m"], ref["r"], ref["e"], 0.2),
        jd.timestep.hertz_max_overlap(ref["m"], ref["r"], ref["e"], 0.2),
        jd.timestep.hertz_max_force(ref["m"], ref["r"], ref["e"], 0.2),
    )
    # theory and the peers' figures agree
    np.testing.assert_allclose([tc, dmax, fmax], BENCH[kind], rtol=2e-4)
    tol = TOL[dtype]
    # end of contact: the overlap crosses zero; interpolate inside the step
    end = _end_time(t, overlap, traj, kind)
    assert abs(end / tc - 1) < tol["theory"]
    assert abs(overlap.max() / dmax - 1) < tol["theory"]
    assert abs(force.max() / fmax - 1) < tol["theory"]
    assert abs(v_out / v_in - 1) < tol["rebound"]


def _end_time(t, overlap, traj, kind):
    """Zero crossing of the overlap, using the gap (negative overlap) after contact."""
    v = traj["velocity"]
    # after the last contact sample the bodies separate at the recorded speed: extrapolate the gap
    k = np.nonzero(overlap > 0)[0][-1]
    rate = (v[k, 1, 0] - v[k, 0, 0]) if kind == "pair" else v[k, 0, -1]
    gap_next = overlap[k] - rate * (t[k + 1] - t[k])  # overlap decreases at the separation speed
    return t[k] + overlap[k] / (overlap[k] - gap_next) * (t[k + 1] - t[k])


@pytest.mark.parametrize("law", ["hertz", "linear"])
@pytest.mark.parametrize("e", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_damped_restitution(law, e):
    normal = jd.Hertz() if law == "hertz" else jd.LinearSpringDashpot(stiffness=jnp.asarray(1.0e7))
    system, state, search, ref = two_sphere_impact(0.2, restitution=e, dt_fraction=0.002, normal=normal)
    if law == "linear":
        zeta = float(jd.contact.damping_ratio(e))
        omega = np.sqrt(1.0e7 / ref["m"])
        tc = np.pi / (omega * np.sqrt(1 - zeta**2))
        system = system.replace(dt=jnp.asarray(tc / 500))
    n = 1000  # 2 t_c: a strongly damped Hertz contact (e = 0.1) lasts 1.51 t_c
    sim = jd.init(system, state, search)
    sim, _ = jd.run(system, sim, n)
    v = np.asarray(sim.state.velocity)
    measured = (v[1, 0] - v[0, 0]) / 0.2
    assert abs(measured / e - 1) < 5e-3, measured


def test_damped_restitution_float32_tier():
    system, state, search, _ = two_sphere_impact(0.2, restitution=0.5, dt_fraction=0.002, dtype=jnp.float32)
    sim, _ = jd.run(system, jd.init(system, state, search), 1000)
    v = np.asarray(sim.state.velocity, dtype=float)
    assert sim.state.velocity.dtype == jnp.float32
    assert abs((v[1, 0] - v[0, 0]) / 0.2 / 0.5 - 1) < 3e-3


def test_clipping_the_tensile_tail_raises_restitution():
    out = {}
    for clip in (False, True):
        system, state, search, _ = two_sphere_impact(0.2, restitution=0.3, dt_fraction=0.002, normal=jd.Hertz(clip_tensile=clip))
        sim, _ = jd.run(system, jd.init(system, state, search), 1000)
        v = np.asarray(sim.state.velocity)
        out[clip] = (v[1, 0] - v[0, 0]) / 0.2
    assert abs(out[False] / 0.3 - 1) < 5e-3
    assert out[True] > 0.36  # prototypes measured 0.397


def test_linear_contact_duration_is_analytic():
    k = 1.0e6
    system, state, search, ref = two_sphere_impact(0.2, normal=jd.LinearSpringDashpot(stiffness=jnp.asarray(k)))
    tc = np.pi * np.sqrt(ref["m"] / k)
    system = system.replace(dt=jnp.asarray(tc / 400))
    sim = jd.init(system, state, search)
    sim, traj = jd.run(system, sim, 500, record_every=1, record=("velocity", "contacts"))
    overlap = np.concatenate([[0.0], traj["contact_overlap"][:, 0, 0]])
    t = np.concatenate([[0.0], traj.time])
    end = _end_time(t, overlap, traj, "pair")
    assert abs(end / tc - 1) < 1e-3
    assert abs(overlap.max() / (0.2 * np.sqrt(ref["m"] / k)) - 1) < 1e-3
