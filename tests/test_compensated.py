"""Compensated positions (jaxdem.compensated): float32 scenes far from the origin are as accurate as near it.

Checked against exact arithmetic (the error-free sum), against float64 (an impact
1 m = 1,000 R from the origin, a small walled pile 2 m away with a moving lid) and
against the plain float32 coordinates they replace, which lose the motion there.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import compensated, integrate
from helpers import cast
from test_extremes import impact, measure

R = 1e-3


def test_two_sum_is_exact_for_any_magnitudes():
    rng = np.random.default_rng(0)
    a = (rng.standard_normal(20_000) * 10.0 ** rng.uniform(-8, 8, 20_000)).astype(np.float32)
    b = (rng.standard_normal(20_000) * 10.0 ** rng.uniform(-8, 8, 20_000)).astype(np.float32)
    s, e = jax.jit(compensated.two_sum)(jnp.asarray(a), jnp.asarray(b))
    assert s.dtype == jnp.float32
    exact = a.astype(np.float64) + b.astype(np.float64)  # exact: two float32 sum exactly in float64
    np.testing.assert_array_equal(np.asarray(s, np.float64) + np.asarray(e, np.float64), exact)
    np.testing.assert_array_equal(np.asarray(s), a + b)  # the rounded sum is the plain one


def test_a_slow_drift_5000_radii_from_the_origin_is_not_lost():
    """1 mm/s at dt = 1e-6 s moves 1e-9 m per step, below half the float32 spacing at 5 m (2.4e-7 m)."""
    mats = jd.Materials.create(1e7, 0.3, 2500.0)
    x0 = np.array([[5.0, -5.0, 2.5]])
    v = np.array([[1e-3, -2e-3, 3e-4]])
    state = cast(jd.State.create(x0, R, mats, velocity=v), jnp.float32)
    steps, dt = 20_000, 1e-6

    def advance(state):
        return jax.lax.fori_loop(0, steps, lambda _, s: integrate.drift(s, jnp.float32(dt), False), state)

    plain = jax.jit(advance)(state)
    comp = jax.jit(advance)(compensated.enable(state, position=x0))
    exact = x0 + steps * np.float32(dt) * v.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(np.asarray(plain.position), np.asarray(state.position))  # plain float32: never moved
    # 2e-5 m moved, to eps^2 |x| per step (the residual's own rounding: 7e-14 m here, 1e-8 R)
    np.testing.assert_allclose(compensated.exact_position(comp) - x0, exact - x0, rtol=1e-5)


def test_float32_impact_5000_radii_from_the_origin_matches_float64():
    """The damped Hertz impact of test_extremes (e = 0.5) 5 m from the origin, where float32's spacing is 4.8e-4 R."""
    system, sim64, ref = impact(offset=0.0)
    at_origin = measure(system, sim64)
    system32, far, _ = impact(offset=5.0, dtype=jnp.float32)  # init switches compensated positions on
    assert far.state.position_residual is not None and far.state.position.dtype == jnp.float32
    got = measure(system32, far)
    np.testing.assert_allclose(got["e"], at_origin["e"], rtol=2e-3)  # the float32 tier of test_extremes
    np.testing.assert_allclose(got["e"], 0.5, rtol=2e-3)
    # without them (init's checks off, so nothing is switched on) each step is rounded to the spacing: no impact to speak of
    plain = jd.init(system32, far.state.replace(position_residual=None), far.search, check=False)
    out, _ = jax.jit(lambda s: jd.rollout(system32, s, 240))(plain), None
    v0, v1 = np.asarray(plain.state.velocity, float), np.asarray(out.state.velocity, float)
    assert abs(-(v1[0, 0] - v1[1, 0]) / (v0[0, 0] - v0[1, 0]) - 0.5) > 0.1  # measured: e = -0.27


def test_beyond_the_compensated_limit_is_refused():
    """100 m with R = 1 mm: the float32 spacing is 7.6e-3 R, above the 1e-3 R the neighbour list allows."""
    with pytest.raises(ValueError, match=r"float32 coordinates reach \|x\| = 100 m.*compensated positions .* reach that far.*Use float64"):
        impact(offset=100.0, dtype=jnp.float32)


def test_a_periodic_cell_is_not_compensated_and_says_so():
    mats = jd.Materials.create(1e7, 0.3, 2500.0)
    cell = jd.Cell.create(np.full(3, 1.0))  # 1,000 R wide in float32
    x = np.array([[0.5, 0.5, 0.5], [0.5 + 2.2 * R, 0.5, 0.5]])
    state = cast(jd.State.create(x, R, mats, cell=cell), jnp.float32)
    assert state.position_residual is None
    system = cast(jd.System(jd.ContactModel(jd.Hertz()), mats, jnp.asarray(1e-6)), jnp.float32)
    with pytest.raises(ValueError, match="not available with a periodic cell or clumps"):
        jd.init(system, state, jd.NeighbourSearch.for_particles(x, np.full(2, R), cell=cell))
    with pytest.raises(ValueError, match="periodic cell"):
        compensated.enable(state)


def test_state_create_keeps_what_float32_cuts_off():
    """With x64 off, float64 positions beyond the plain limit keep their remainder; near the origin nothing is added."""
    far = np.array([[1.0 + 1e-9, 2.0, 3.0], [1.0 + 2 * R, 2.0 + 3e-9, 3.0]])
    with jax.enable_x64(False):
        mats = jd.Materials.create(1e7, 0.3, 2500.0)
        state = jd.State.create(far, R, mats)
        near = jd.State.create(far - np.array([1.0, 2.0, 3.0]), R, mats)
    assert state.position.dtype == jnp.float32 and near.position_residual is None
    rounded = far.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(np.asarray(state.position_residual), (far - rounded).astype(np.float32))
    np.testing.assert_allclose(compensated.exact_position(state), far, rtol=0, atol=1e-14)


def _pile(offset, dtype, compensate=True):
    """27 spheres in a box with a lid moving down, 2 m (2,000 R) from the origin if ``offset``; 1,000 steps."""
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=0.4, restitution=0.5)
    rng = np.random.default_rng(1)
    grid = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = (grid + 0.5) * 2.1 * R + rng.uniform(-0.04, 0.04, grid.shape) * R + offset
    v = rng.uniform(-0.1, 0.1, grid.shape)
    lower, upper = np.full(3, offset), np.full(3, offset + 6.3 * R)
    walls = jd.box_walls(lower, upper)
    walls = walls.replace(velocity=walls.velocity.at[-1].set(jnp.asarray([0.0, 0.0, -0.02])))  # the lid
    state = jd.State.create(x, R, mats, velocity=v, walls=walls)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(2e-6), gravity=jnp.asarray([0.0, 0.0, -9.81]))
    state32 = cast(state, dtype)
    if compensate and dtype == jnp.float32 and offset:
        state32 = compensated.enable(state32, position=x)  # start exactly where the float64 scene starts
    search = jd.NeighbourSearch.for_particles(x, np.full(len(x), R), skin=0.2 * R, box=np.stack([lower, upper]))
    sim = jd.init(cast(system, dtype), state32, search, check=compensate)
    out, _ = jd.run(cast(system, dtype), sim, 1000)
    return compensated.exact_position(out.state) - offset


def test_a_walled_pile_2_m_from_the_origin_follows_float64():
    """Measured: float32 at the origin 1.7e-4 R from float64 after 1,000 steps, compensated 2 m away 1.1e-4 R,
    plain float32 there 0.1 R (the cell list, the pair and wall tables and a moving wall all compensated)."""
    reference = _pile(0.0, jnp.float64)
    near32 = np.abs(_pile(0.0, jnp.float32) - reference).max()
    far32 = np.abs(_pile(2.0, jnp.float32) - reference).max()
    assert near32 < 1e-3 * R  # float32 at the origin: rounding-level differences, grown through the collisions
    assert far32 < max(3 * near32, 1e-5 * R)  # compensated, 2,000 R away: as close as at the origin
    plain = np.abs(_pile(2.0, jnp.float32, compensate=False) - reference).max()
    assert plain > 100 * far32  # plain float32 there: the contacts and the slow motion are lost to rounding


def test_a_float32_config_3_m_from_the_origin_runs_and_resumes_as_at_the_origin(tmp_path):
    """End to end: a walled float32 lattice config placed 3 m (3,000 R) out settles like the same config at the
    origin (heights above the floor to rounding), and its checkpoint (residuals included) resumes."""
    from jaxdem import config, io, job

    def scene(offset):
        return config.validate({
            "precision": 32, "title": f"far{offset}", "output": {"picture": False},
            "particles": {"kind": "lattice", "shape": [2, 2, 3], "spacing": 2.2e-3, "radius": 1e-3, "origin": [offset] * 3, "jitter": 0.02},
            "walls": {"lower": [offset - 0.002] * 3, "upper": [offset + 0.007, offset + 0.007, offset + 0.01]},
            "time": {"steps": 600, "dt": 1e-5}, "record": {"count": 2, "fields": ["position"]},
        })

    ends = {}
    for offset in (0.0, 3.0):
        sim, path = job.run(scene(offset), out=tmp_path / str(offset), progress=False)
        assert (sim.state.position_residual is not None) == (offset > 0) and sim.state.position.dtype == jnp.float32
        ends[offset] = compensated.exact_position(sim.state) - (offset - 0.002), path
    np.testing.assert_allclose(ends[3.0][0], ends[0.0][0], atol=2e-4 * R)
    sim, _ = job.resume(ends[3.0][1], extra_steps=300, progress=False)
    assert int(sim.step) == 900 and sim.state.position_residual is not None
    assert io.open(ends[3.0][1]).sizes["time"] == 3
