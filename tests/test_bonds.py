"""Bonds (jaxdem.bonds): a bonded beam against beam theory, breakage at the set strengths, agglomerates."""

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_grad_matches_fd

import jaxdem as jd
from jaxdem import bonds as jb

R, RHO = 1e-3, 2500.0
KN, KS = 1e10, 4e9  # bond stiffness per area [Pa/m]
STRONG = 1e15  # strengths that the beam tests never reach [Pa]
D = 2 * R * (1 + 1e-4)  # centre spacing: the spheres do not touch, only the bonds act
A, I = np.pi * R**2, np.pi * R**4 / 4


LOCAL = jd.LocalDamping(0.7)


def _chain(n, dim=3, law=None, load=None, driven_velocity=None, dt=2e-6, damping=LOCAL):
    mats = jd.Materials.create(1e8, 0.3, RHO, friction=0.5, restitution=0.5)
    x = np.zeros((n, dim))
    x[:, 0] = D * np.arange(n)
    driven = np.zeros(n, bool)
    driven[0] = True
    v = np.zeros((n, dim))
    if driven_velocity is not None:
        driven[-1] = True
        v[-1] = driven_velocity
    state = jd.State.create(x, R, mats, velocity=v, driven=driven)
    law = law or jb.ParallelBond(KN, KS, STRONG, STRONG)
    force = None
    if load is not None:
        force = np.zeros((n, dim))
        force[-1] = load
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(dt), applied_force=None if force is None else jnp.asarray(force),
                       damping=damping, bonds=law)
    pairs = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, state.radius, brute_force=True), bonds=jb.BondState.create(pairs, dim))
    return system, sim


@pytest.mark.parametrize("dim", [3, 2])
def test_axial_load_matches_EA_over_L(dim):
    n, p = 6, 1e-2
    area = A if dim == 3 else 2 * R  # unit thickness in 2D
    kn, ks = KN * A / area, KS * A / area  # the same bond stiffnesses kbar A in both (unscaled, the 2D shear spring
    # would be 640x stiffer and dt above its critical step: jaxdem.stable_step refuses it)
    system, sim = _chain(n, dim, law=jb.ParallelBond(kn, ks, STRONG, STRONG), load=np.eye(dim)[0] * p)
    sim, _ = jd.run(system, sim, 6000)
    stretch = float(sim.state.position[-1, 0]) - (n - 1) * D
    ea = kn * area * D  # E A of the equivalent beam, L = (n - 1) d
    assert stretch == pytest.approx(p * (n - 1) * D / ea, rel=1e-4)
    np.testing.assert_allclose(np.asarray(sim.bonds.normal_force), p, rtol=1e-4)


def test_cantilever_tip_deflection_matches_beam_theory():
    n, p = 11, 1e-4
    system, sim = _chain(n, 3, load=np.array([0.0, p, 0.0]))
    sim, _ = jd.run(system, sim, 40000)
    deflection = float(sim.state.position[-1, 1])
    arms = D * (n - 1.5 - np.arange(n - 1))  # lever arm of each bond from the load
    discrete = np.sum(p * arms**2 / (KN * I)) + (n - 1) * p / (KS * A)
    assert deflection == pytest.approx(discrete, rel=2e-3)
    length, ei = (n - 1) * D, KN * I * D
    beam = p * length**3 / (3 * ei) + p * length / (KS * A * D)  # Euler-Bernoulli + shear (GA = kbar_s A d)
    assert deflection == pytest.approx(beam, rel=5e-3)
    np.testing.assert_allclose(np.asarray(sim.bonds.shear_force)[:, 1], p, rtol=2e-3)  # on i: pulled along the load


@pytest.mark.parametrize("law", ["parallel", "contact"])
def test_tensile_breakage_at_the_set_strength(law):
    sigma_c, v = 1e4, 4e-3
    if law == "parallel":
        bond, limit = jb.ParallelBond(KN, KS, sigma_c, STRONG), sigma_c * A
    else:
        bond, limit = jb.ContactBond(KN * A, KS * A, sigma_c * A, STRONG), sigma_c * A
    dt = 2e-6
    system, sim = _chain(2, 3, law=bond, driven_velocity=[v, 0.0, 0.0], damping=None, dt=dt)
    _, traj = jd.run(system, sim, 300, record_every=1, record=["force"])
    f = traj["force"][:, 0, 0]  # bond pull on the fixed sphere
    increment = KN * A * v * dt
    assert f.max() == pytest.approx(limit, abs=increment)
    assert f.max() < limit
    broke = np.nonzero((f == 0) & (np.arange(len(f)) > 5))[0][0]
    assert np.all(f[broke:] == 0)
    assert traj.time[broke] == pytest.approx(limit / (KN * A * v), abs=2 * dt)


def test_shear_breakage_at_the_set_strength():
    tau_c, v, dt = 1e4, 4e-3, 2e-6
    system, sim = _chain(2, 3, law=jb.ParallelBond(KN, KS, STRONG, tau_c), driven_velocity=[0.0, v, 0.0], damping=None, dt=dt)
    sim, traj = jd.run(system, sim, 400, record_every=1, record=["force"])
    f = np.linalg.norm(traj["force"][:, 0], axis=1)
    assert not bool(sim.bonds.intact[0])
    assert f.max() == pytest.approx(tau_c * A, rel=2e-2)
    assert f.max() < tau_c * A * (1 + 1e-9)


def test_bond_forces_conserve_momentum_and_angular_momentum():
    x = jb.agglomerate(4 * R, R, 3)
    pairs = jb.bond_pairs(x, R, gap=1e-3)
    rng = np.random.default_rng(0)
    mats = jd.Materials.create(1e8, 0.3, RHO)
    state = jd.State.create(x, R, mats, velocity=rng.normal(0, 1e-3, x.shape), angular_velocity=rng.normal(0, 1.0, x.shape))
    law = jb.ParallelBond(KN, KS, STRONG, STRONG)
    out, f, t = jb.bond_forces(law, jb.BondState.create(pairs, 3), state, 1e-5)
    out, f, t = jb.bond_forces(law, out, state, 0.0)
    np.testing.assert_allclose(np.asarray(f).sum(0), 0.0, atol=1e-12 * np.abs(f).max())
    total = np.cross(np.asarray(state.position), np.asarray(f)).sum(0) + np.asarray(t).sum(0)
    np.testing.assert_allclose(total, 0.0, atol=1e-12 * np.abs(t).max())
    assert np.abs(t).max() > 0


def test_agglomerate_lattice_and_bonds():
    x = jb.agglomerate(5 * R, R, 3)
    pairs = jb.bond_pairs(x, R, gap=1e-3)
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    np.testing.assert_allclose(d, 2 * R, rtol=1e-9)
    coordination = np.bincount(pairs.ravel(), minlength=len(x))
    assert coordination.max() == 12  # FCC
    assert np.all(np.linalg.norm(x, axis=1) <= 4 * R * (1 + 1e-9))
    x2 = jb.agglomerate(5 * R, R, 2)
    assert np.bincount(jb.bond_pairs(x2, R, 1e-3).ravel()).max() == 6  # hexagonal
    with pytest.raises(ValueError, match="particle_radius"):
        jb.agglomerate(R, 2 * R)


def test_gradient_wrt_bond_stiffness_matches_finite_differences():
    system, sim = _chain(3, 3, load=np.array([1e-3, 1e-3, 0.0]), damping=None)

    def tip(kn):
        s = jd.rollout(system.replace(bonds=system.bonds.replace(normal_stiffness=kn)), sim, 60)
        return jnp.sum(s.state.position[-1] ** 2) * 1e6

    assert_grad_matches_fd(tip, KN)


def test_bad_bond_input_raises():
    system, sim = _chain(2)
    with pytest.raises(ValueError, match="ParallelBond.tensile_strength must be finite and > 0"):
        jd.init(system.replace(bonds=jb.ParallelBond(KN, KS, -1.0, STRONG)), sim.state, bonds=sim.bonds)
    with pytest.raises(ValueError, match="exactly when System.bonds"):
        jd.init(system, sim.state)
    with pytest.raises(ValueError, match="bonds.pairs must index particles"):
        jd.init(system, sim.state, bonds=jb.BondState.create([[0, 5]], 3))
    with pytest.raises(ValueError, match="two different particles"):
        jb.BondState.create([[1, 1]], 3)


def test_lab_tests_refuse_bonds_until_the_stress_includes_them():
    from jaxdem import lab

    system, sim = _chain(3)
    with pytest.raises(ValueError, match=r"System\.bonds: the lab's stress .* do not include bond forces yet"):
        lab.control.start(system, sim)
