"""Shared scene builders and oracles for the tests.

Tolerances: ``pytest.approx(x, rel=...)`` also accepts anything within its default ``abs=1e-12``, which for an
expected value below 1e-12 / rel is the looser of the two: pass ``abs=0.0`` there (a full-suite audit of the
twenty-fifth session found five such comparisons, now explicit). ``np.testing.assert_allclose`` has ``atol=0``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import jaxdem as jd
from jaxdem.scenes import _cast

# the impact scene of shared/BENCHMARKS.md
R, E, NU, RHO = 0.01, 7.0e10, 0.3, 2600.0

def cast(tree, dtype):
    return _cast(tree, dtype)


def two_sphere_impact(speed, restitution=1.0, dt_fraction=0.01, dim=3, normal=None, tangential=None, dtype=jnp.float64, friction=0.0):
    """Two identical spheres touching at t = 0, approaching at ``speed`` (relative)."""
    mats = jd.Materials.create(E, NU, RHO, friction=friction, restitution=restitution)
    x = np.zeros((2, dim))
    x[1, 0] = 2 * R
    v = np.zeros((2, dim))
    v[0, 0], v[1, 0] = speed / 2, -speed / 2
    state = jd.State.create(x, R, mats, velocity=v)
    m_eff, r_eff, e_eff = float(state.mass[0]) / 2, R / 2, E / (2 * (1 - NU**2))
    tc = jd.hertz_contact_time(m_eff, r_eff, e_eff, speed)
    model = jd.ContactModel(normal or jd.Hertz(), tangential)
    system = jd.System(model, mats, jnp.asarray(dt_fraction * tc))
    search = jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True)
    return cast(system, dtype), cast(state, dtype), search, dict(m=m_eff, r=r_eff, e=e_eff, tc=tc)


def sphere_wall_impact(speed, restitution=1.0, dt_fraction=0.01, dtype=jnp.float64, dim=3):
    mats = jd.Materials.create(E, NU, RHO, restitution=restitution)
    x = np.zeros((1, dim))
    x[0, -1] = R
    v = np.zeros((1, dim))
    v[0, -1] = -speed
    walls = jd.Planes.create(np.zeros(dim), np.eye(dim)[-1])
    state = jd.State.create(x, R, mats, velocity=v, walls=walls)
    m_eff, e_eff = float(state.mass[0]), E / (2 * (1 - NU**2))
    tc = jd.hertz_contact_time(m_eff, R, e_eff, speed)
    system = jd.System(jd.ContactModel(jd.Hertz()), mats, jnp.asarray(dt_fraction * tc))
    search = jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True)
    return cast(system, dtype), cast(state, dtype), search, dict(m=m_eff, r=R, e=e_eff, tc=tc)


def random_cluster(n, dim, key=0, polydispersity=1.0, packing=0.5, radius=1e-3, inflate=1.05):
    """Random sequential placement in a cube, then radii inflated by ``inflate``.

    Gives many contacts (for force oracles) without the deep overlaps that the
    runner rejects. Returns positions, radii and the cube's side.
    """
    rng = np.random.default_rng(key)
    r = radius * (1 + (polydispersity - 1) * rng.random(n))
    vol = np.sum(np.pi * r**2 if dim == 2 else 4 / 3 * np.pi * r**3) / packing
    side = vol ** (1 / dim) + 2 * r.max()  # centres stay r from the faces
    x = np.zeros((n, dim))
    for i in range(n):
        for _ in range(10_000):
            p = r[i] + rng.random(dim) * (side - 2 * r[i])
            if i == 0:
                break
            d = np.linalg.norm(x[:i] - p, axis=1)
            if np.all(d > r[:i] + r[i]):
                break
        else:
            raise RuntimeError("random_cluster: could not place a particle; lower the packing")
        x[i] = p
    return x, r * inflate, side


def spinning_cluster(model, dim=3, n=60, key=3, steps=100, polydispersity=1.0):
    """A random cluster of spinning particles (brute-force list) run ``steps`` steps with ``model``.

    Returns the system, the initial SimState and the SimState after the run.
    """
    x, r, _ = random_cluster(n, dim, key=key, polydispersity=polydispersity, packing=0.5 if dim == 2 else 0.35, inflate=1.1)
    mats = jd.Materials.create(5e6, 0.3, 2500.0, friction=0.5, restitution=0.5)
    rng = np.random.default_rng(key)
    state = jd.State.create(x, r, mats, velocity=rng.normal(0, 0.05, x.shape), angular_velocity=rng.normal(0, 20.0, (n, 1 if dim == 2 else 3)))
    system = jd.System(model, mats, jnp.asarray(1e-6))
    sim0 = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True), check=False)
    return system, sim0, jd.run(system, sim0, steps)[0]


def assert_pairs_opposite(values, idx, least=10):
    """Per-slot values (N, K, d) of an AllPairs list are equal and opposite in the two rows of each pair."""
    values, idx = np.asarray(values), np.asarray(idx)
    i, k = np.nonzero(np.abs(values).sum(-1) > 0)
    j = idx[i, k]
    assert len(i) > least
    np.testing.assert_allclose(values[i, k], -values[j, i - (i > j)], rtol=1e-9, atol=1e-12 * np.abs(values).max())


def assert_grad_matches_fd(fn, p0, rel=1e-5, step=1e-6):
    """jax.grad of the scalar ``fn`` at ``p0`` equals the central difference with step ``step * p0`` (and is non-zero)."""
    import jax

    f = jax.jit(fn)
    g = float(jax.grad(fn)(jnp.asarray(p0)))
    h = step * p0
    fd = (float(f(jnp.asarray(p0 + h))) - float(f(jnp.asarray(p0 - h)))) / (2 * h)
    assert g != 0.0
    np.testing.assert_allclose(g, fd, rtol=rel)
    return g
