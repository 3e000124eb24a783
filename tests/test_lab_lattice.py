"""Periodic lattices of equal Hertz spheres under servo-controlled isotropic compression.

Closed form (O'Sullivan 2011 §9.4): with centre spacing l and contact force f,
p = f / l^2 for simple cubic (3 contacts per sphere, l^3 per sphere) and
p = 2 sqrt(2) f / l^2 for face-centred cubic (6 contacts per sphere, l^3 / sqrt(2)
per sphere); f itself is Hertz's 4/3 E* sqrt(R/2) (2R - l)^{3/2}.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import lab
from jaxdem.cell import Cell
from jaxdem.damping import LocalDamping

R, E, NU, RHO = 1e-3, 1e8, 0.3, 2500.0
P0 = 1.0e5


def _lattice(kind):
    if kind == "sc":
        n, a = 3, 2 * R
        basis = np.zeros((1, 3))
    else:
        n, a = 2, 2 * np.sqrt(2) * R
        basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 1, 3)
    x = ((g + basis[None] + 0.25) * a).reshape(-1, 3)
    return x, n * a


@pytest.mark.parametrize("kind, factor", [("sc", 1.0), ("fcc", 2 * np.sqrt(2))])
def test_lattice_mean_stress_matches_closed_form(kind, factor):
    x, side = _lattice(kind)
    mats = jd.Materials.create(E, NU, RHO, friction=0.3, restitution=0.5)
    state = jd.State.create(x, R, mats, cell=Cell.create([side] * 3))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(0.1 * jd.rayleigh_step(R, RHO, E, NU)), damping=LocalDamping(0.7))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, cell=state.cell, brute_force=True))
    stage = lab.Stage.create([True] * 3, stress=P0, max_rate=50.0)
    run, rec = lab.run_stage(system, lab.begin(system, sim), stage, 20_000, 500, until=lab.converged(stage, 1e-4, 1e-6))
    assert len(rec["time"]) < 40  # converged before the step limit
    sigma = rec["stress"][-1]
    np.testing.assert_allclose(np.diagonal(sigma), P0, rtol=1e-4)  # the servo reached the target
    np.testing.assert_allclose(sigma - np.diag(np.diagonal(sigma)), 0.0, atol=1e-6 * P0)
    # closed form with the measured contact force and spacing
    from jaxdem.forces import particle_contacts

    state = run.sim.state
    pc = particle_contacts(system, state, run.sim.neighbours.idx, jd.slot_history(run.sim), 0.0)
    fn = np.asarray(pc.normal_force)[np.asarray(pc.overlap) > 0]
    assert fn.size == state.count * (6 if kind == "sc" else 12)
    np.testing.assert_allclose(fn, fn.mean(), rtol=1e-6)  # all contacts carry the same force
    h = np.asarray(state.cell.shape)
    np.testing.assert_allclose(h, np.diag([h[0, 0]] * 3), rtol=1e-9, atol=1e-15)  # stayed cubic
    l_spacing = h[0, 0] / (3 if kind == "sc" else 2) / (1 if kind == "sc" else np.sqrt(2))
    p = np.trace(sigma) / 3
    assert p == pytest.approx(factor * fn.mean() / l_spacing**2, rel=5e-3)
    e_star = E / (2 * (1 - NU**2))
    f_hertz = 4 / 3 * e_star * np.sqrt(R / 2) * (2 * R - l_spacing) ** 1.5
    assert fn.mean() == pytest.approx(f_hertz, rel=5e-3)
    assert p == pytest.approx(factor * f_hertz / l_spacing**2, rel=5e-3)
