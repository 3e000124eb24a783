"""Size distributions (Kolmogorov–Smirnov against closed forms) and random packings without overlap."""

import jax
import numpy as np
import pytest
from scipy import stats
from scipy.spatial import cKDTree

from jaxdem.specimen import Grading, LogNormal, Monodisperse, Uniform
from jaxdem.specimen import generate as gen

KEY = jax.random.key(2024)
N = 4000


def _ks(radii, cdf):
    return stats.kstest(radii, cdf).pvalue


def test_uniform_by_number_and_by_mass_follow_their_closed_forms():
    a, b = 1e-3, 3e-3
    assert _ks(Uniform(a, b).sample(KEY, N), stats.uniform(a, b - a).cdf) > 0.01
    # equal mass per radius interval in 3D -> number density ~ r^-3: F(r) = (a^-2 - r^-2) / (a^-2 - b^-2)
    r = Uniform(a, b, by="mass").sample(KEY, N)
    assert _ks(r, lambda x: (a**-2 - np.clip(x, a, b) ** -2) / (a**-2 - b**-2)) > 0.01
    # 2D disks: number density ~ r^-2: F(r) = (1/a - 1/r) / (1/a - 1/b)
    r2 = Uniform(a, b, by="mass", dim=2).sample(KEY, N)
    assert _ks(r2, lambda x: (1 / a - 1 / np.clip(x, a, b)) / (1 / a - 1 / b)) > 0.01
    # and the wrong law is rejected: the test has power
    assert _ks(r, stats.uniform(a, b - a).cdf) < 1e-6


def test_lognormal_by_number_and_by_mass():
    median, sigma = 1e-3, 0.25
    assert _ks(LogNormal(median, sigma).sample(KEY, N), stats.lognorm(s=sigma, scale=median).cdf) > 0.01
    # Hatch–Choate: a lognormal by mass (volume, r^3) has the number median median e^{-3 sigma^2}
    r = LogNormal(median, sigma, by="mass").sample(KEY, N)
    assert _ks(r, stats.lognorm(s=sigma, scale=median * np.exp(-3 * sigma**2)).cdf) > 0.01


def test_grading_curve_is_reproduced():
    curve = Grading(sizes=(0.3e-3, 0.6e-3, 1.18e-3, 2.36e-3, 4.75e-3), percent_passing=(0, 12, 45, 85, 100))
    r = curve.sample(KEY, 2_000_000)  # by mass the few coarse grains dominate: many samples for a sharp check
    np.testing.assert_allclose(curve.passing(r), curve.percent_passing, atol=0.3)  # percent points, by mass
    assert _ks(r[:N], curve.cdf) > 0.01
    assert 2 * r.min() >= 0.3e-3 and 2 * r.max() <= 4.75e-3


def test_sampling_is_reproducible_from_the_key():
    d = LogNormal(1e-3, 0.3)
    np.testing.assert_array_equal(d.sample(KEY, 100), d.sample(KEY, 100))
    assert not np.array_equal(d.sample(KEY, 100), d.sample(jax.random.key(1), 100))
    np.testing.assert_array_equal(Monodisperse(2e-3).sample(KEY, 5), 2e-3)


@pytest.mark.parametrize("bad,message", [
    (lambda: Uniform(2e-3, 1e-3), "need 0 < r_min < r_max"),
    (lambda: Uniform(1e-3, 2e-3, by="volume"), "by must be 'number' or 'mass'"),
    (lambda: LogNormal(1e-3, -0.1), "sigma must be finite and > 0"),
    (lambda: Monodisperse(0.0), "radius must be finite and > 0 m"),
    (lambda: Grading((1e-3, 2e-3), (0, 90)), "percent_passing must rise from 0 to 100"),
    (lambda: Grading((2e-3, 1e-3), (0, 100)), "sizes must be > 0 and strictly increasing"),
    (lambda: Uniform(1e-3, 2e-3).sample(KEY, 0), "n must be >= 1"),
])
def test_bad_distributions_are_refused(bad, message):
    with pytest.raises(ValueError, match=message):
        bad()


def _min_gap(pos, radii, box=None):
    tree = cKDTree(pos, boxsize=box)
    pairs = tree.query_pairs(2 * radii.max(), output_type="ndarray")
    d = pos[pairs[:, 0]] - pos[pairs[:, 1]]
    if box is not None:
        d -= box * np.round(d / box)
    return (np.linalg.norm(d, axis=1) - radii[pairs].sum(1)).min()


def test_random_packing_in_a_periodic_box_has_no_overlap():
    radii = Uniform(0.8e-3, 1.2e-3).sample(KEY, 2000)
    region = gen.Box((0.0, 0.0, 0.0), (0.035, 0.035, 0.035), periodic=True)
    pos = gen.random_packing(KEY, radii, region)
    assert gen.solid_fraction(radii, region) > 0.2
    assert np.all((pos >= 0) & (pos < 0.035))
    assert _min_gap(pos, radii, 0.035) >= 0.0  # across the faces too
    np.testing.assert_array_equal(pos, gen.random_packing(KEY, radii, region))  # reproducible


def test_random_packing_in_a_box_and_a_cylinder_stays_inside():
    radii = Uniform(0.5e-3, 2.5e-3).sample(KEY, 400)  # size ratio 5
    box = gen.Box((0.0, 0.0, 0.0), (0.03, 0.03, 0.05))
    pos = gen.random_packing(KEY, radii, box)
    assert np.all(pos - radii[:, None] >= 0) and np.all(pos + radii[:, None] <= np.array([0.03, 0.03, 0.05]))
    assert _min_gap(pos, radii) >= 0.0
    cyl = gen.Cylinder(radius=0.015, height=0.04)
    pos = gen.random_packing(KEY, radii[:200], cyl)
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) + radii[:200] <= 0.015 + 1e-15)
    assert _min_gap(pos, radii[:200]) >= 0.0
    disk_radii = Uniform(0.5e-3, 1e-3, dim=2).sample(KEY, 200)
    disks = gen.random_packing(KEY, disk_radii, gen.Box((0.0, 0.0), (0.03, 0.03)))
    assert disks.shape == (200, 2) and _min_gap(disks, disk_radii) >= 0.0


def test_overfull_region_is_reported_not_looped():
    radii = np.full(500, 1e-3)
    with pytest.raises(gen.GenerationError, match=r"placed \d+ of 500 particles \(solid fraction 0\.\d+\)"):
        gen.random_packing(KEY, radii, gen.Box((0.0, 0.0, 0.0), (0.01, 0.01, 0.01)), attempts=200)


# --- compaction and deposition (small assemblies; the 10k-sphere benchmark lives in experiments/) ---

def test_spatial_order_is_the_z_curve_of_the_cells():
    # a 4 x 4 grid of cell centres, shuffled: the order must be the Morton (Z) curve with x as the low bit
    cells = np.array([(i, j) for j in range(4) for i in range(4)], float)
    shuffled = np.random.default_rng(3).permutation(len(cells))
    order = gen.spatial_order((cells[shuffled] + 0.5) * 0.1, width=0.1)
    z = [(0, 0), (1, 0), (0, 1), (1, 1), (2, 0), (3, 0), (2, 1), (3, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 2), (3, 2), (2, 3), (3, 3)]
    assert [tuple(int(c) for c in row) for row in cells[shuffled][order]] == z


def test_spatial_order_puts_contacting_particles_close_in_memory():
    radii = np.full(2000, 0.01)
    x = gen.random_packing(jax.random.key(1), radii, gen.Box((0, 0, 0), (0.5, 0.5, 0.5)))
    pairs = cKDTree(x).query_pairs(0.03, output_type="ndarray")
    order = gen.spatial_order(x, radii=radii)
    assert sorted(order.tolist()) == list(range(len(x)))  # a permutation
    rank = np.empty(len(x), int)
    rank[order] = np.arange(len(x))
    # RSA leaves the particles in random order (mean index gap ~ N/3); in Z-order contacts are ~10x closer
    assert np.median(np.abs(rank[pairs[:, 0]] - rank[pairs[:, 1]])) < 0.1 * np.median(np.abs(pairs[:, 0] - pairs[:, 1]))


@pytest.mark.parametrize("position, width, message", [
    (np.zeros((4, 4)), None, "position must be"),
    (np.array([[0.0, np.nan]]), None, "position must be"),
    (np.zeros((4, 3)), -1.0, "width must be"),
    (np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), 1e-30, "more than 2"),
])
def test_spatial_order_refuses_bad_input(position, width, message):
    with pytest.raises(ValueError, match=message):
        gen.spatial_order(position, width=width)


def test_config_random_particles_are_stored_in_z_order():
    from jaxdem import config

    cfg = config.validate({"particles": {"kind": "random", "count": 200, "lower": [0.0, 0.0, 0.0], "upper": [0.02, 0.02, 0.02],
                                         "seed": 4, "size": {"kind": "uniform", "r_min": 5e-4, "r_max": 8e-4}},
                           "materials": {"young": 1e9, "density": 2650.0}}, "test")
    p = config._particles(cfg.particles, np.float64)
    assert len(p["radius"]) == 200 and p["radius"].min() >= 5e-4
    assert np.array_equal(gen.spatial_order(p["position"], radii=p["radius"]), np.arange(200))  # sorted: the identity


import jax.numpy as jnp  # noqa: E402

import jaxdem as jd  # noqa: E402
from jaxdem.specimen import compact  # noqa: E402

L = 0.012


def _loose(n, friction, seed=3):
    key = jax.random.key(seed)
    radii = Uniform(0.8e-3, 1.2e-3).sample(key, n)
    pos = gen.random_packing(key, radii, gen.Box((0.0, 0.0, 0.0), (L, L, L)))
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=friction, restitution=0.3)
    state = jd.State.create(pos, radii, mats, walls=jd.box_walls([0.0, 0.0, 0.0], [L, L, L]))
    return jd.System(model=jd.ContactModel(jd.Hertz(), jd.Mindlin()), materials=mats, dt=jnp.asarray(1e-5)), state


@pytest.fixture(scope="module")
def expanded():
    """100 frictional spheres grown by radius expansion to porosity 0.45 in a wall box (one run for two tests)."""
    system, state = _loose(100, 0.3)
    return system, state, compact.expand_radii(system, state, [0.0, 0.0, 0.0], [L, L, L], porosity=0.45, stages=6, relax_steps=300)


def test_radius_expansion_reaches_the_target_porosity_in_equilibrium(expanded):
    system, state, rep = expanded
    assert abs(rep.porosity - 0.45) < 0.005
    # worst contact at ~30 kPa on E = 10 MPa spheres (mean delta/R ~ 0.08): no runaway overlap
    assert rep.unbalanced_force_ratio < 1e-2 and rep.max_overlap_ratio < 0.3 and rep.wall_stress > 0
    with pytest.raises(ValueError, match=r"porosity must be in \(0, 0\.\d+\)"):
        compact.expand_radii(system, state, [0.0, 0.0, 0.0], [L, L, L], porosity=0.9)


def test_friction_during_expansion_gives_dense_and_loose_specimens_at_the_same_stress():
    porosity = {}
    for mu in (0.0, 0.5):
        system, state = _loose(100, mu)
        rep = compact.expand_to_stress(system, state, [0.0, 0.0, 0.0], [L, L, L], stress=1e4, growth=0.02, relax_steps=300)
        assert abs(rep.wall_stress - 1e4) <= 0.02 * 1e4
        porosity[mu] = rep.porosity
    assert porosity[0.0] < porosity[0.5] - 0.03, porosity  # frictionless compaction packs denser


def test_deposition_settles_every_particle_into_the_container():
    key = jax.random.key(5)
    radii = Uniform(0.8e-3, 1.2e-3).sample(key, 80)
    pos = gen.random_packing(key, radii, gen.Box((0.0, 0.0, 0.0), (0.008, 0.008, 0.03)))
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=0.5, restitution=0.3)
    state = jd.State.create(pos, radii, mats, walls=jd.box_walls([0.0, 0.0, 0.0], [0.008, 0.008, 0.0], open_top=True))
    system = jd.System(model=jd.ContactModel(jd.Hertz(), jd.Mindlin()), materials=mats, dt=jnp.asarray(1e-5),
                       gravity=jnp.asarray([0.0, 0.0, -9.81]))
    search = jd.NeighbourSearch.for_particles(pos, radii, box=[0.008, 0.008, 0.03])
    # 30,000 settling steps: the packing is chaotic, and with 20,000 one realisation (that of the runner whose
    # rebuilds run between steps, equal to the scanned step's to 6e-17 m after 5,000 steps) still had a late
    # rearrangement moving (KE 1.7x the bound below); after 30,000 both realisations are 4-12x below it
    sim = compact.deposit(system, state, layers=3, interval_steps=1500, settle_steps=30000, search=search)
    x = np.asarray(sim.state.position)
    assert not np.any(np.asarray(sim.state.driven)), "every layer released"
    assert np.all(x - radii[:, None] > -0.05 * radii[:, None]) and np.all(x[:, :2] + radii[:, None] < 0.008 * 1.0 + 0.05e-3)
    ke = 0.5 * float(jnp.sum(sim.state.mass[:, None] * sim.state.velocity**2))
    assert ke < 1e-6 * float(jnp.sum(sim.state.mass)) * 9.81 * 2e-3
    assert x[:, 2].max() < 0.6 * pos[:, 2].max()  # the cloud has collapsed into a packing


def test_specimen_save_load_round_trip(tmp_path):
    from jaxdem import specimen

    system, state = _loose(30, 0.3)
    path = specimen.save(tmp_path / "spec.h5", state, attrs={"porosity": 0.7})
    back = specimen.load(path, system.materials)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(back)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # and a config can start from it
    from jaxdem import config

    scene = config.build(config.validate({"particles": {"kind": "file", "path": str(path)}, "walls": {"lower": [0.0, 0.0, 0.0], "upper": [L, L, L]},
                                          "time": {"steps": 10}, "record": {"every": 10}}))
    np.testing.assert_array_equal(np.asarray(scene.state.position), np.asarray(state.position))


def test_slab_porosity_splits_each_sphere_exactly():
    mats = jd.Materials.create(1e7, 0.3, 2500.0)
    state = jd.State.create([[0.5, 0.5, 1.0], [0.5, 0.5, 2.5]], [0.5, 0.25], mats)
    phi = compact.slab_porosity(state, [0.0, 1.0, 2.0, 3.0], area=1.0)
    v1, v2 = 4 / 3 * np.pi * 0.5**3, 4 / 3 * np.pi * 0.25**3
    np.testing.assert_allclose(1 - phi, [v1 / 2, v1 / 2, v2], rtol=1e-12)  # the first sphere is cut at its equator


def test_slab_porosity_splits_each_disk_exactly_in_2d():
    mats = jd.Materials.create(1e7, 0.3, 2500.0)
    r = 0.5
    state = jd.State.create([[0.5, 1.0], [0.5, 2.0 + r / 2]], [r, r], mats)
    phi = compact.slab_porosity(state, [0.0, 1.0, 2.0, 3.0], area=1.0)  # area = slab width in 2D
    half, disk = np.pi * r**2 / 2, np.pi * r**2
    segment = r**2 * np.arccos(0.5) - (r / 2) * np.sqrt(r**2 - r**2 / 4)  # the second disk's cap below y = 2
    np.testing.assert_allclose(1 - phi, [half, half + segment, disk - segment], rtol=1e-12)


def test_under_compaction_heights_follow_ladds_criterion():
    # Ladd (1978) / Jiang et al. (2003): U_i = U_1 - (U_1 - U_L)(i - 1)/(L - 1), h_i = (H/L)[(i - 1) + (1 + U_i)]
    u, h = compact.under_compaction_heights(0.09, 5, 0.08)
    np.testing.assert_allclose(u, [0.08, 0.06, 0.04, 0.02, 0.0], atol=1e-15)
    np.testing.assert_allclose(h, [0.01944, 0.03708, 0.05472, 0.07236, 0.09], rtol=1e-12)
    u, h = compact.under_compaction_heights(0.03, 3, 0.2, under_compaction_top=0.05)
    np.testing.assert_allclose(h, 0.01 * (np.arange(3) + 1 + np.array([0.2, 0.125, 0.05])), rtol=1e-12)
    u, h = compact.under_compaction_heights(0.03, 3, [0.1, 0.02, 0.0])  # a non-linear criterion: one U_i per layer
    np.testing.assert_allclose(h, [0.011, 0.0202, 0.03], rtol=1e-12)
    with pytest.raises(ValueError, match="under_compaction must be a number U_1 or 3 values"):
        compact.under_compaction_heights(0.03, 3, [0.1, 0.0])
    with pytest.raises(ValueError, match="layers must be >= 2"):
        compact.under_compaction_heights(0.03, 1, 0.1)


@pytest.fixture(scope="module")
def layered_2d():
    """Two equal-mass layers of 2D disks, the first under-compacted by U_1 = 0.15."""
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=0.1, restitution=0.3)
    return compact.layered_compaction(jax.random.key(3), Uniform(0.6e-3, 1.2e-3), mats, jd.ContactModel(jd.Hertz(), jd.Mindlin()),
                                      [0.008], 0.009, 2, 0.12, under_compaction=0.15, lid_speed=0.5, relax_steps=300,
                                      particles_per_layer=12)


def test_layered_compaction_builds_equal_mass_layers_to_ladds_heights(layered_2d):
    res = layered_2d
    np.testing.assert_allclose(res.under_compaction, [0.15, 0.0])
    np.testing.assert_allclose(res.lid_heights, [0.0045 * 1.15, 0.009])
    np.testing.assert_allclose(res.targets, [1 - 0.88 / 1.15, 0.12])  # layer i alone, the layers below at their final thickness
    np.testing.assert_allclose(res.layer_tops, [0.0045, 0.009])
    state = res.sim.state
    assert state.count == 24
    x, r = np.asarray(state.position), np.asarray(state.radius)
    # equal mass: each layer (12 disks) holds the solid of one final slab at the target porosity, so the whole box is at n_p
    np.testing.assert_allclose([np.sum(np.pi * r[:12] ** 2), np.sum(np.pi * r[12:] ** 2)], 0.88 * 0.008 * 0.0045, rtol=1e-12)
    assert x[:, 1].max() < 0.009 and np.all((x[:, 0] > 0) & (x[:, 0] < 0.008))
    # the last lid stops at H: the box [0, H] holds all of it but the caps pressed into the floor and the lid
    below, above = 1 - compact.slab_porosity(state, [-0.002, 0.0, 0.009, 0.011], area=0.008)[[0, 2]]
    clipped = (0.002 * below + 0.002 * above) / 0.009
    whole = compact.slab_porosity(state, [0.0, 0.009], area=0.008)[0]
    np.testing.assert_allclose(whole, 0.12 + clipped, rtol=1e-9)
    assert 0 < clipped < 0.01
    assert res.unbalanced_force_ratio[-1] < 0.01 and res.lid_stress[-1] > 0
    assert 0 < res.inertial_number[-1] < 0.1


def test_later_compaction_densifies_the_under_compacted_layer(layered_2d):
    # the mechanism of the method: the lid of stage 2 stops at H, below what layer 2 alone needs
    # (h_2 - h_1 < H / 2), so the bottom layer, left at n ~ 0.23 by stage 1, must be compressed
    res = layered_2d
    first, last = res.profiles[0, 0], res.profiles[1, 0]
    assert first > 0.19 and last < first - 0.05
    assert np.isnan(res.profiles[0, 1])
    assert res.lid_stress[1] > res.lid_stress[0]  # the bottom layer now carries a larger stress than its own compaction gave it


def test_quality_report_of_a_compacted_specimen(expanded):
    from jaxdem import specimen

    system, _, rep = expanded
    q = specimen.quality(rep.sim, system, [0.0, 0.0, 0.0], [L, L, L], layers=3)
    # the analysis clips the parts of spheres pressed into the walls (delta ~ 0.1 R at 30 kPa): slightly more pore space
    assert rep.porosity <= float(q.porosity) < rep.porosity + 0.005
    np.testing.assert_allclose(float(q.void_ratio), float(q.porosity) / (1 - float(q.porosity)))
    assert 3.5 < float(q.Z) < 8 and float(q.Z_mechanical) >= float(q.Z) * 0.9
    assert 0 <= float(q.rattler_fraction) < 0.5
    assert q.layer_porosity.shape == (3,) and float(q.porosity_spread) < 0.1
    # the Love-Weber mean stress equals the wall stress of the compaction report within 5 % (quasi-static)
    assert abs(float(q.stress_p) - rep.wall_stress) < 0.05 * rep.wall_stress
    assert float(q.stress_ratio) < 0.3  # radius expansion loads isotropically (q/p small; 100 spheres: noisy)
    # the fabric anisotropy is that of the contact normals found by brute force (Ouadfel-Rothenburg a)
    x, r = np.asarray(rep.sim.state.position), np.asarray(rep.sim.state.radius)
    pairs = cKDTree(x).query_pairs(2 * r.max(), output_type="ndarray")
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    touching = np.linalg.norm(d, axis=1) < r[pairs].sum(1)
    n = d[touching] / np.linalg.norm(d[touching], axis=1)[:, None]
    dev = n.T @ n / len(n) - np.eye(3) / 3
    np.testing.assert_allclose(float(q.fabric_anisotropy), np.sqrt(1.5 * np.sum((7.5 * dev) ** 2)), rtol=1e-9)


def _periodic_specimen(seed, n=120, fraction=0.3):
    radii = np.asarray(LogNormal(1e-3, 0.2).sample(jax.random.key(seed), n))
    side = (gen.solid_volume(radii, 3) / fraction) ** (1 / 3)
    pos = gen.random_packing(jax.random.key(seed + 1), radii, gen.Box((0.0,) * 3, (side,) * 3, periodic=True))
    mats = jd.Materials.create(1e9, 0.3, 2650.0, friction=0.5, restitution=0.5)
    state = jd.State.create(pos, radii, mats, cell=jd.Cell.create([side] * 3))
    dt = 0.15 * float(jd.rayleigh_step(float(radii.min()), 2650.0, 1e9, 0.3))
    return jd.System(model=jd.ContactModel(jd.Hertz(), jd.Mindlin()), materials=mats, dt=jnp.asarray(dt)), state


@pytest.fixture(scope="module")
def periodic_pair():
    """The same random gas compacted to 100 kPa in its periodic cell, frictionless (dense) and with mu = 0.5 (loose)."""
    system, state = _periodic_specimen(3, n=60)  # measured: e = 0.51 (mu = 0) and 0.70 (mu = 0.5)
    # a list sized for the dense end state (fraction 0.3 -> ~0.65) from the start: one compilation, no reallocation
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, cell=state.cell, capacity_multiplier=3.5)
    return {mu: compact.compact_periodic(system, state, 1e5, friction=mu, strain_per_step=5e-5, search=search) for mu in (0.0, 0.5)}


def test_periodic_compaction_reaches_the_target_stress_dense_and_loose(periodic_pair):
    for mu, res in periodic_pair.items():
        sigma = np.diagonal(res.stress)
        np.testing.assert_allclose(sigma, 1e5, rtol=0.02, err_msg=f"mu = {mu}")  # every normal stress within 2 %
        assert res.unbalanced_force_ratio < 0.01
        assert res.coordination > 3.0
        cell = np.asarray(res.sim.state.cell.shape)
        np.testing.assert_allclose(cell - np.diag(np.diagonal(cell)), 0.0, atol=1e-15)  # an isotropic servo keeps the cell a box
    dense, loose = periodic_pair[0.0], periodic_pair[0.5]
    assert dense.void_ratio < loose.void_ratio - 0.03, (dense.void_ratio, loose.void_ratio)
    assert dense.coordination > loose.coordination


def test_periodic_compaction_refuses_bad_input():
    system, state = _periodic_specimen(4, n=20)
    with pytest.raises(ValueError, match="needs a periodic State.cell"):
        compact.compact_periodic(system, state.replace(cell=None), 1e5)
    with pytest.raises(ValueError, match="stress must be a finite target mean stress > 0 Pa"):
        compact.compact_periodic(system, state, -1.0)
    with pytest.raises(ValueError, match="strain_per_step must be in"):
        compact.compact_periodic(system, state, 1e5, strain_per_step=0.5)
