"""Fabric, coordination, rattlers, porosity and the force network against hand-computed cases
(O'Sullivan §10.2-10.7)."""

import numpy as np
import pytest
from helpers import random_cluster

import jaxdem as jd
import jaxdem.analysis as da
from jaxdem import plot
from jaxdem.analysis.frames import slots
from jaxdem.analysis.packing import clipped_volume, disk_in_rectangle, sphere_in_box

R = 1.0e-3
MATS = jd.Materials.create(1e7, 0.3, 2500.0)


def lattice_state(dim, n, spacing=2 * R * 0.999, walls=False):
    idx = np.stack(np.meshgrid(*[np.arange(n)] * dim, indexing="ij"), -1).reshape(-1, dim).astype(float)
    x = R + idx * spacing
    planes = jd.box_walls(np.full(dim, 1e-7), x.max(0) + R - 1e-7) if walls else None  # every wall touches
    return jd.State.create(x, R, MATS, walls=planes)


def pair_frames(normals, forces=None, seed=0):
    """Disjoint touching pairs, one per normal (2R - 1e-6 apart along it), far from each other."""
    m, dim = normals.shape
    grid = np.stack(np.unravel_index(np.arange(m), (int(np.ceil(m ** (1 / dim))) + 1,) * dim), -1)
    xi = grid * 10 * R
    x = np.concatenate([xi, xi + (2 * R - 1e-6) * normals])
    rows = np.concatenate([np.arange(m), np.arange(m) + m])
    cols = np.concatenate([np.arange(m) + m, np.arange(m)])
    index, overlap = slots(rows, cols, np.full(2 * m, 1e-6), 2 * m)
    force = None
    if forces is not None:  # force on i from j, and the mirror
        per = np.concatenate([forces, -forces])
        _, force = slots(rows, cols, per, 2 * m)
    return da.Frames(time=[0.0], position=x[None], radius=np.full(2 * m, R), contact_index=index[None],
                     contact_overlap=overlap[None], contact_force=None if force is None else force[None], single=True)


def test_lattice_fabric_coordination_and_graph():
    n = 6
    square = da.frames(lattice_state(2, n))
    fab = da.fabric(square)
    np.testing.assert_allclose(fab.fabric.values, np.eye(2) / 2, atol=1e-12)
    np.testing.assert_allclose(fab.branch_fabric.values, (2 * R * 0.999) ** 2 * np.eye(2) / 2, rtol=1e-12)
    assert float(fab.a) < 1e-12 and int(fab.contacts) == 2 * n * (n - 1)
    co = da.coordination(square)
    np.testing.assert_allclose(float(co.Z), 4 * (n - 1) / n, rtol=1e-12)
    # without walls the edge particles have 3 contacts and the corners 2 (< 3): corners are rattlers,
    # and then the edge particles next to them fall to 2, and so on: the whole square unravels
    assert int(co.rattlers) == n * n
    graph = da.contact_graph(square)
    assert (int(graph.clusters), int(graph.largest_cluster), int(graph.cycles)) == (1, n * n, (n - 1) ** 2)
    # a hexagon of 7 disks: 12 contacts, 4 along each of 3 directions 60 degrees apart
    angles = np.arange(6) * np.pi / 3
    hexagon = np.concatenate([np.zeros((1, 2)), 2 * R * 0.999 * np.c_[np.cos(angles), np.sin(angles)]])
    hexagonal = da.fabric(da.frames(jd.State.create(hexagon, R, MATS)))
    assert int(hexagonal.contacts) == 12
    np.testing.assert_allclose(hexagonal.fabric.values, np.eye(2) / 2, atol=1e-12)
    cubic = da.frames(lattice_state(3, 4))
    np.testing.assert_allclose(da.fabric(cubic).fabric.values, np.eye(3) / 3, atol=1e-12)
    np.testing.assert_allclose(float(da.coordination(cubic).Z), 6 * 3 / 4, rtol=1e-12)
    chain = da.fabric(da.frames(jd.State.create(np.c_[np.arange(5) * 2 * R * 0.999, np.zeros(5)], R, MATS)))
    np.testing.assert_allclose(chain.fabric.values, np.diag([1.0, 0.0]), atol=1e-12)
    np.testing.assert_allclose([float(chain.a), float(chain.direction)], [2.0, 0.0], atol=1e-12)


def test_walls_hold_a_lattice_together():
    co = da.coordination(da.frames(lattice_state(2, 5, walls=True)))
    assert int(co.rattlers) == 0 and float(co.Z_mechanical) == pytest.approx(float(co.Z))
    assert int(co.wall_contacts.sum()) == 4 * 5


def test_rattlers_removed_iteratively():
    # core: 4 particles all touching each other (3 contacts each: stable in 2D);
    # B touches core 0 and 1 and A; A touches only B. A goes first (1 < 3), then B (2 < 3).
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (4, 0), (4, 1), (4, 5)]
    rows = np.array([p for a, b in pairs for p in (a, b)])
    cols = np.array([p for a, b in pairs for p in (b, a)])
    index, overlap = slots(rows, cols, np.full(len(rows), 1e-6), 7)
    x = np.random.default_rng(0).random((7, 2))  # positions do not matter for the topology
    f = da.Frames(time=[0.0], position=x[None], radius=np.full(7, 0.1), contact_index=index[None], contact_overlap=overlap[None])
    co = da.coordination(f)
    np.testing.assert_array_equal(co.rattler.values[0], [False, False, False, False, True, True, True])  # 6 has no contact
    np.testing.assert_allclose(float(co.Z_mechanical[0]), 3.0)
    np.testing.assert_allclose(float(co.Z[0]), 2 * len(pairs) / 7)


def test_rattler_in_a_real_packing_hole():
    state = lattice_state(2, 5, walls=True)
    x = np.asarray(state.position).copy()
    r = np.full(len(x), R)
    r[12] = 0.5 * R  # the centre particle shrinks: it touches nothing
    co = da.coordination(da.frames(jd.State.create(x, r, MATS, walls=state.walls)))
    assert np.flatnonzero(co.rattler.values).tolist() == [12]
    # its four neighbours keep 3 contacts and stay
    assert int(co.rattlers) == 1


def test_isotropic_random_packing_fabric_is_identity_over_d():
    x, r, _ = random_cluster(1000, 3, key=3, packing=0.35, inflate=1.08)
    f = da.frames(jd.State.create(x, r, MATS))
    fab = da.fabric(f)
    count = int(fab.contacts)
    assert count > 400
    np.testing.assert_allclose(fab.fabric.values, np.eye(3) / 3, atol=4 * np.sqrt(4 / 45 / count))
    # many uniformly random normals: the statistical error shrinks as 1/sqrt(N_c)
    rng = np.random.default_rng(1)
    for dim in (2, 3):
        normals = rng.normal(size=(20_000, dim))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        phi = da.fabric(pair_frames(normals)).fabric.values
        np.testing.assert_allclose(phi, np.eye(dim) / dim, atol=0.01)


def _sample(density, dim, m, rng, bound):
    out = []
    while sum(len(o) for o in out) < m:
        v = rng.normal(size=(4 * m, dim))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        out.append(v[rng.random(4 * m) * bound < density(v)])
    return np.concatenate(out)[:m]


def test_fourier_fit_recovers_a_known_2d_distribution_and_force_anisotropies():
    rng = np.random.default_rng(2)
    a, theta_a, a_n, theta_n, a_t, f0 = 0.5, 0.7, 0.3, 0.9, 0.2, 10.0
    cos2 = lambda n, t0: np.cos(2 * (np.arctan2(n[:, 1], n[:, 0]) - t0))
    normals = _sample(lambda n: 1 + a * cos2(n, theta_a), 2, 100_000, rng, 1 + a)
    theta = np.arctan2(normals[:, 1], normals[:, 0])
    fn = f0 * (1 + a_n * cos2(normals, theta_n))
    ft = -f0 * a_t * np.sin(2 * (theta - theta_n))
    tangent = np.stack([-normals[:, 1], normals[:, 0]], 1)
    force_on_i = -(fn[:, None] * normals + ft[:, None] * tangent)  # the force on j from i is fn n + ft t
    ros = da.rose(pair_frames(normals, force_on_i), bins=36)
    tol = 4 / np.sqrt(len(normals))
    np.testing.assert_allclose([float(ros.a), float(ros.theta_a)], [a, theta_a], atol=3 * tol)
    np.testing.assert_allclose([float(ros.a_n), float(ros.theta_n)], [a_n, theta_n], atol=5 * tol)
    np.testing.assert_allclose([float(ros.a_t), float(ros.theta_t)], [a_t, theta_n], atol=6 * tol)
    np.testing.assert_allclose(float(ros.f0), f0, rtol=tol)
    width = 2 * np.pi / 36
    np.testing.assert_allclose(float(ros.density.sum()) * width, 1.0, rtol=1e-12)
    # the histogram follows the fitted curve within its counting noise
    noise = np.sqrt(ros.fit.values / (2 * len(normals) * width))
    assert np.all(np.abs(ros.density.values - ros.fit.values) < 5 * noise + 0.01)
    # the same fit from the fabric tensor
    np.testing.assert_allclose(float(da.fabric(pair_frames(normals)).a), float(ros.a), rtol=1e-12)


def test_3d_fabric_anisotropy_recovers_a_known_distribution():
    rng = np.random.default_rng(4)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    a_ij = q @ np.diag([0.6, -0.2, -0.4]) @ q.T  # traceless
    normals = _sample(lambda n: 1 + np.einsum("ci,ij,cj->c", n, a_ij, n), 3, 100_000, rng, 1.6)
    fab = da.fabric(pair_frames(normals))
    np.testing.assert_allclose(fab.anisotropy.values, a_ij, atol=0.03)
    np.testing.assert_allclose(float(fab.a), np.sqrt(1.5 * np.sum(a_ij * a_ij)), atol=0.03)


def test_3d_rose_density_follows_a_known_axisymmetric_distribution(tmp_path):
    rng = np.random.default_rng(5)
    a_zz = 0.8  # E(n) = (1/4 pi)[1 + a_ij n_i n_j], a = diag(-a_zz/2, -a_zz/2, a_zz): more contacts along z
    a_ij = np.diag([-0.5 * a_zz, -0.5 * a_zz, a_zz])
    m = 100_000
    normals = _sample(lambda n: 1 + np.einsum("ci,ij,cj->c", n, a_ij, n), 3, m, rng, 1 + a_zz)
    ros = da.rose(pair_frames(normals), bins=24, polar_bins=8)  # 3D frames -> rose_3d
    assert ros.density.dims == ("polar", "azimuth")
    cell = 2 * np.pi / (8 * 24)
    np.testing.assert_allclose(float(ros.density.sum()) * cell, 0.5, rtol=1e-12)  # the hemisphere holds half of E
    np.testing.assert_allclose(ros.anisotropy.values, a_ij, atol=0.03)
    # each cell's density follows the fit within its counting noise (contacts per cell ~ m Omega E)
    noise = np.sqrt(ros.fit.values / (2 * m * cell))
    assert np.all(np.abs(ros.density.values - ros.fit.values) < 5 * noise)
    # the meridian section is the closed form (1/4 pi)[1 + a_zz (3 cos^2 - 1)/2] of the fitted a_zz
    fitted = float(ros.anisotropy.values[2, 2])
    closed = (1 + fitted * (3 * np.cos(ros.polar.values) ** 2 - 1) / 2) / (4 * np.pi)
    np.testing.assert_allclose(ros.meridian_fit.values, closed, atol=0.01 / (4 * np.pi))
    np.testing.assert_allclose(ros.meridian_density.values, closed, atol=0.03 / (4 * np.pi))
    # isotropic normals: E = 1/(4 pi) everywhere within noise
    iso = da.rose_3d(pair_frames(_sample(lambda n: np.ones(len(n)), 3, m, rng, 1.0)), azimuth_bins=24, polar_bins=8)
    assert np.all(np.abs(iso.density.values * 4 * np.pi - 1) < 5 * np.sqrt(4 * np.pi / (2 * m * cell)))
    assert float(iso.a) < 0.03
    assert plot.rose(ros, tmp_path / "rose3d.png").stat().st_size > 10_000


def test_porosity_of_lattices_whole_and_by_cell():
    n = 4
    # square lattice of touching disks filling a box exactly: n = 1 - pi/4, also in cells cut through the centres
    x = R + np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2) * 2 * R
    state = jd.State.create(x, R, MATS, walls=jd.box_walls(np.zeros(2), np.full(2, 2 * R * n)))
    po = da.porosity(da.frames(state), bins=(2 * n - 1, 3))
    np.testing.assert_allclose(float(po.porosity), 1 - np.pi / 4, rtol=1e-12)
    np.testing.assert_allclose(float(po.void_ratio), (1 - np.pi / 4) / (np.pi / 4), rtol=1e-12)
    # cells offset from the lattice: their solid areas still add up to all the disks
    cells = po.cell_porosity.values
    np.testing.assert_allclose(np.mean(1 - cells), np.pi / 4, rtol=1e-12)
    quarter = da.porosity(da.frames(state), region=(np.full(2, R), np.full(2, R + 2 * R * (n - 1))), bins=n - 1)
    np.testing.assert_allclose(quarter.cell_porosity.values, 1 - np.pi / 4, rtol=1e-12)
    cubic = jd.State.create(R + np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2 * R, R, MATS)
    pc = da.porosity(da.frames(cubic), region=(np.full(3, R), np.full(3, 5 * R)), bins=2)
    np.testing.assert_allclose(pc.cell_porosity.values, 1 - np.pi / 6, rtol=1e-9)


def test_clipped_areas_and_volumes_against_formulas():
    r, h = 1.0, 0.4  # a chord at distance h from the centre
    segment = r * r * np.arccos(h / r) - h * np.sqrt(r * r - h * h)
    np.testing.assert_allclose(disk_in_rectangle(0.0, 0.0, r, -2.0, 2.0, h, 3.0), segment, rtol=1e-14)
    np.testing.assert_allclose(disk_in_rectangle(0.0, 0.0, r, 0.0, 2.0, 0.0, 2.0), np.pi / 4, rtol=1e-14)
    cap = np.pi * (r - h) ** 2 * (2 * r + h) / 3
    c = np.zeros(3)
    big = np.full(3, 5.0)
    for axis in range(3):
        lower = -big.copy()
        lower[axis] = h
        np.testing.assert_allclose(clipped_volume(c, r, lower, big), cap, rtol=1e-14)  # closed form
        np.testing.assert_allclose(sphere_in_box(c[None], np.asarray([r]), lower[None], big[None]), cap, rtol=1e-7)  # quadrature
    quarter = np.array([-5.0, 0.0, 0.0])
    np.testing.assert_allclose(clipped_volume(c, r, quarter, big), np.pi / 3, rtol=1e-12)  # a box edge through the centre
    np.testing.assert_allclose(clipped_volume(c, r, np.zeros(3), big), np.pi / 6, rtol=1e-7)  # a corner
    # box edges off-centre: the segment integral against the general quadrature (independent code paths)
    rng = np.random.default_rng(3)
    centres = rng.uniform(-1, 1, (500, 3))
    lo, hi = np.array([-5.0, 0.2, -0.3]), np.full(3, 5.0)
    np.testing.assert_allclose(clipped_volume(centres, np.ones(500), lo, hi),
                               sphere_in_box(centres, np.ones(500), np.broadcast_to(lo, (500, 3)), np.broadcast_to(hi, (500, 3))),
                               atol=5e-7 * 4 / 3 * np.pi)
    # a sphere cut by a box edge region, against a fine Monte Carlo estimate
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(2_000_000, 3))
    pts = pts[np.sum(pts**2, 1) <= 1]
    lo, hi = np.array([-0.3, 0.2, -2.0]), np.array([0.5, 2.0, 0.6])
    frac = np.mean(np.all((pts >= lo) & (pts <= hi), axis=1))
    np.testing.assert_allclose(clipped_volume(c, r, lo, hi), frac * 4 / 3 * np.pi, rtol=5e-3)
    # grid cells partition the particles of a random 3D packing exactly
    x, rad, side = random_cluster(60, 3, key=1, packing=0.3, inflate=1.0)  # all inside the cube
    f = da.Frames(time=[0.0], position=x[None], radius=rad)
    po = da.porosity(f, region=(np.zeros(3), np.full(3, side)), bins=3)
    np.testing.assert_allclose(np.sum(1 - po.cell_porosity.values) / 27, np.sum(4 / 3 * np.pi * rad**3) / side**3, rtol=1e-7)


def test_force_network_distribution_and_strong_weak_split():
    rng = np.random.default_rng(7)
    normals = rng.normal(size=(500, 2))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    fn = rng.exponential(2.0, 500)
    f = pair_frames(normals, -fn[:, None] * normals)
    dist = da.force_distribution(f, bins=60, max_ratio=100.0)
    np.testing.assert_allclose(float(dist.density.sum()) * 100.0 / 60, 1.0, rtol=1e-12)
    np.testing.assert_allclose(float(dist.mean_force), fn.mean(), rtol=1e-12)
    sw = da.strong_weak(f, volume=1.0)
    strong = fn > fn.mean()
    np.testing.assert_array_equal(sw.contacts.values, [strong.sum(), (~strong).sum()])
    total = da.stress(f, volume=1.0, walls=False).stress.values
    np.testing.assert_allclose(sw.stress.sum("network").values, total, rtol=1e-12)
    by_hand = (2 * R - 1e-6) * np.einsum("c,ci,cj->ij", fn[strong], normals[strong], normals[strong])  # sum f_n l n (x) n
    np.testing.assert_allclose(sw.stress.sel(network="strong").values, by_hand, rtol=1e-12)
    assert float(sw.p.sel(network="strong")) > 0  # compression positive


def test_bad_inputs_are_refused_with_the_parameter_named():
    f = da.frames(lattice_state(2, 3))
    with pytest.raises(ValueError, match="network"):
        da.fabric(f, network="medium")
    with pytest.raises(ValueError, match="no forces"):
        da.stress(f, volume=1.0)
    with pytest.raises(ValueError, match="no walls to bound it"):
        da.porosity(f)
    with pytest.raises(ValueError, match="no walls to bound it"):
        da.stress(f)
    with pytest.raises(ValueError, match="region"):
        da.porosity(f, region=(np.ones(2), np.zeros(2)))
    with pytest.raises(ValueError, match="polar_bins is a 3D option"):
        da.rose(da.frames(lattice_state(2, 3)), polar_bins=4)
    with pytest.raises(ValueError, match="polar_bins must be a positive integer"):
        da.rose(da.frames(lattice_state(3, 2)), polar_bins=0)
    with pytest.raises(ValueError, match="needs 3D"):
        da.rose_3d(da.frames(lattice_state(2, 3)))
    with pytest.raises(TypeError, match="cannot read"):
        da.frames(42)


def test_periodic_cell_uses_minimum_image_branch_vectors():
    side = 0.01
    x = np.array([[0.0005, 0.005], [side - 0.0005, 0.005]])  # touching across the x boundary, 1 mm apart
    index, overlap = slots(np.array([0, 1]), np.array([1, 0]), np.full(2, 1e-3), 2)
    f = da.Frames(time=[0.0], position=x[None], radius=np.full(2, R), contact_index=index[None], contact_overlap=overlap[None],
                  period=[side, 0.0], single=True)
    np.testing.assert_allclose(f.branch[0, 0, 0], [-0.001, 0.0], atol=1e-15)
    np.testing.assert_allclose(da.fabric(f).fabric.values, np.diag([1.0, 0.0]), atol=1e-12)
