"""Energy: conservation without dissipation, a closed balance with it."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from helpers import random_cluster


def _box_scene(dim, friction, restitution, gravity, n=40, seed=0, speed=0.3, dt_fraction=1 / 60):
    x, r, side = random_cluster(n, dim, key=seed, packing=0.3, polydispersity=1.5, inflate=1.0)
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=friction, restitution=restitution)
    walls = jd.box_walls(np.zeros(dim), np.full(dim, side))
    rng = np.random.default_rng(seed)
    state = jd.State.create(x, r, mats, velocity=rng.normal(0, speed, (n, dim)), walls=walls)
    model = jd.ContactModel(jd.Hertz(), jd.Mindlin() if friction > 0 else None)
    g = None if not gravity else jnp.asarray(np.eye(dim)[-1] * -9.81)
    m = float(state.mass.min()) / 2
    tc = jd.hertz_contact_time(m, float(r.min()) / 2, 1e7 / (2 * 0.91), 2 * speed * 3)
    system = jd.System(model, mats, jnp.asarray(tc * dt_fraction), g, track_energy=True)
    return system, state


def _energy_run(system, state, n_steps, every):
    """Initial total energy, and the energy records of an n_steps run."""
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius))
    e0 = float(jd.energies(system, sim)["total"])
    _, traj = jd.run(system, sim, n_steps, record_every=every, record=("energy",))
    return e0, traj


@pytest.mark.parametrize("dim", [2, 3])
def test_undamped_frictionless_assembly_conserves_energy(dim):
    # velocity Verlet's energy error is bounded and O(dt^2): dt = t_c/500 of the
    # fastest collisions keeps it below 1e-6 (t_c/120 gives 1e-5, t_c/60 4e-5)
    system, state = _box_scene(dim, friction=0.0, restitution=1.0, gravity=False, dt_fraction=1 / 500)
    e0, traj = _energy_run(system, state, 100_000, 500)
    total = traj["energy_total"]
    collisions_happened = traj["energy_normal_elastic"].max() > 0
    assert collisions_happened
    assert np.max(np.abs(total - e0)) / e0 < 1e-6


@pytest.mark.parametrize("dim", [2, 3])
def test_damped_frictional_balance_closes(dim):
    # dissipation is accumulated as dt F_k . v_k with full-step velocities and
    # reported at whole steps, which makes the balance second order in dt:
    # max error 3e-5 at t_c/60, 2e-6 at t_c/240, 1.2e-7 at t_c/960 (3D)
    system, state = _box_scene(dim, friction=0.5, restitution=0.5, gravity=True, dt_fraction=1 / 100)
    e0, traj = _energy_run(system, state, 20_000, 250)
    dissipated = traj["energy_normal_damping"] + traj["energy_tangential_damping"] + traj["energy_sliding"]
    # a real test: most of the initial energy has been dissipated
    assert dissipated[-1] > 0.3 * e0
    assert traj["energy_sliding"][-1] > 0 and traj["energy_tangential_damping"][-1] > 0
    assert np.max(np.abs(traj["energy_total"] - e0)) / e0 < 1e-4
