"""Stress and strain measures against hand-computed cases (O'Sullivan §9.4, §9.5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
import jaxdem.analysis as da

R, DELTA, K = 1.0e-3, 1.0e-5, 1.0e4


def compressed_lattice(dim, n=4, thickness=None):
    """n^dim spheres on a cubic lattice in a box, every contact (walls included) at overlap DELTA.

    Linear springs of stiffness K on all contacts, so every contact force is
    f = K DELTA. Spacing l = 2R - DELTA; the walls sit R - DELTA beyond the
    outer centres, so the box side is L = n l - DELTA.
    """
    l = 2 * R - DELTA
    side = n * l - DELTA
    idx = np.stack(np.meshgrid(*[np.arange(n)] * dim, indexing="ij"), -1).reshape(-1, dim)
    x = (R - DELTA) + idx * l
    mats = jd.Materials.create(1e7, 0.3, 2500.0, restitution=0.9)
    state = jd.State.create(x, R, mats, walls=jd.box_walls(np.zeros(dim), np.full(dim, side)), thickness=thickness)
    system = jd.System(jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(K))), mats, jnp.asarray(1e-6))
    return system, state, l, side


@pytest.mark.parametrize("dim", [2, 3])
def test_lattice_stress_equals_closed_form(dim):
    n = 4
    system, state, l, side = compressed_lattice(dim, n)
    f = da.frames(state, system=system)
    force = K * DELTA
    # whole sample (walls included): each of the n^(d-1) rows carries f across the side L
    expected = n ** (dim - 1) * force / side ** (dim - 1)
    s = da.stress(f)
    np.testing.assert_allclose(s.stress.values, expected * np.eye(dim), rtol=1e-12, atol=1e-9 * expected)
    assert s.stress.attrs["units"] == ("N/m" if dim == 2 else "Pa")
    assert s.stress.dims == ("i", "j") and list(s.i.values) == ["x", "y", "z"][:dim]
    np.testing.assert_allclose(float(s.p), expected, rtol=1e-12)
    assert abs(float(s.q)) < 1e-9 * expected
    # boundary stress from the wall forces: the same (the mean wall pressure)
    for at_contacts in (False, True):
        b = da.boundary_stress(f, at_contacts=at_contacts)
        np.testing.assert_allclose(b.stress.values, expected * np.eye(dim), rtol=1e-12, atol=1e-9 * expected)
    # interior contacts only: n^(d-1) rows of (n-1) contacts, each f l
    inner = da.stress(f, walls=False)
    np.testing.assert_allclose(np.diag(inner.stress.values), n ** (dim - 1) * (n - 1) * force * l / side**dim, rtol=1e-12)
    # an interior particle: 2 d contacts, arm l/2 each: sigma^p = f l / V_p on the diagonal
    ps = da.particle_stress(f)
    vp = np.pi * R**2 if dim == 2 else 4 / 3 * np.pi * R**3
    centre = np.flatnonzero(np.all(np.isclose(np.asarray(state.position), (R - DELTA) + l, rtol=0), axis=1))[0]
    np.testing.assert_allclose(ps.stress.values[centre], force * l / vp * np.eye(dim), rtol=1e-12, atol=1e-9 * force * l / vp)
    # the volume-weighted particle stresses add up to the sample stress
    total = np.einsum("n,nij->ij", f.particle_volume, ps.stress.values) / float(s.volume)
    np.testing.assert_allclose(total, s.stress.values, rtol=1e-12, atol=1e-9 * expected)


def test_lattice_stress_sub_region_and_thickness():
    n, t = 4, 0.5e-3
    system, state, l, _ = compressed_lattice(2, n, thickness=t)
    f = da.frames(state, system=system, thickness=t)
    # a region holding the 2 x 2 inner particles: their contacts, seen from inside, carry f with arm l/2
    lo, hi = R - DELTA + 0.5 * l, R - DELTA + 2.5 * l
    s = da.stress(f, region=(np.full(2, lo), np.full(2, hi)))
    # each inner particle: 4 contacts of force f at arm (l/2): V_p sigma^p_xx = 2 f l/2 = f l
    expected = 4 * K * DELTA * l / ((hi - lo) ** 2 * t)
    np.testing.assert_allclose(np.diag(s.stress.values), expected, rtol=1e-12)
    assert s.stress.attrs["units"] == "Pa"


def test_invariants_known_states():
    tri = da.invariants(np.diag([3.0, 1.0, 1.0]))  # triaxial compression
    np.testing.assert_allclose([tri["p"], tri["q"], tri["lode"], tri["b"]], [5 / 3, 2.0, 0.0, 0.0], atol=1e-12)
    ext = da.invariants(np.diag([3.0, 3.0, 1.0]))  # triaxial extension
    np.testing.assert_allclose([ext["p"], ext["q"], ext["lode"], ext["b"]], [7 / 3, 2.0, np.pi / 3, 1.0], atol=1e-7)
    mid = da.invariants(np.diag([3.0, 2.0, 1.0]))
    np.testing.assert_allclose([mid["b"], mid["lode"]], [0.5, np.pi / 6], atol=1e-12)
    # 2D: principal values 3 and 1 rotated by 30 degrees
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    rot = np.array([[c, -s], [s, c]])
    two = da.invariants(rot @ np.diag([3.0, 1.0]) @ rot.T)
    np.testing.assert_allclose([two["p"], two["q"], two["ratio"], two["angle"]], [2.0, 1.0, 0.5, np.pi / 6], atol=1e-12)
    np.testing.assert_allclose(np.abs(two["direction"][:, 0]), [c, s], atol=1e-12)


def test_kernels_run_under_jit_and_match_numpy():
    rng = np.random.default_rng(0)
    force, lever = rng.normal(size=(5, 7, 3)), rng.normal(size=(5, 7, 3))
    mask = rng.random((5, 7)) > 0.3
    vol = rng.random(5) + 1.0
    ref = da.love_weber(force, lever, mask, vol)
    expected = -np.einsum("tc,tci,tcj->tij", mask, force, lever) / vol[:, None, None]
    np.testing.assert_allclose(ref, expected, rtol=1e-12)
    out = jax.jit(da.love_weber)(jnp.asarray(force), jnp.asarray(lever), jnp.asarray(mask), jnp.asarray(vol))
    np.testing.assert_allclose(out, ref, rtol=1e-12)
    inv_np = da.invariants(ref)
    inv_jax = jax.jit(da.invariants)(jnp.asarray(ref))
    for key in ("p", "q", "lode", "b", "principal"):
        np.testing.assert_allclose(inv_jax[key], inv_np[key], rtol=1e-9, atol=1e-12)
    grad = jax.grad(lambda f: da.invariants(da.love_weber(f, jnp.asarray(lever), jnp.asarray(mask), 1.0))["p"].sum())(jnp.asarray(force))
    assert np.all(np.isfinite(grad))


def affine_frames(dim, gradient, n=200, seed=0):
    rng = np.random.default_rng(seed)
    x0 = rng.random((n, dim)) * 0.05
    frames = [x0, x0 + 0.5 * x0 @ gradient.T, x0 + x0 @ gradient.T + 0.003]  # rigid translation added
    return da.Frames(time=[0.0, 1.0, 2.0], position=np.stack(frames), radius=np.full(n, 1e-3))


@pytest.mark.parametrize("dim", [2, 3])
def test_uniform_strain_recovered_by_best_fit_and_delaunay(dim):
    rng = np.random.default_rng(dim)
    gradient = 0.02 * rng.normal(size=(dim, dim))
    f = affine_frames(dim, gradient)
    eps = -(gradient + gradient.T) / 2
    bf = da.best_fit_strain(f)
    np.testing.assert_allclose(bf.gradient.values[2], gradient, atol=1e-13)
    np.testing.assert_allclose(bf.gradient.values[1], 0.5 * gradient, atol=1e-13)
    np.testing.assert_allclose(bf.strain.values[2], eps, atol=1e-13)
    np.testing.assert_allclose(bf.volumetric.values[2], np.trace(eps), atol=1e-13)
    np.testing.assert_allclose(bf.jacobian.values[2], np.linalg.det(np.eye(dim) + gradient), rtol=1e-13)
    np.testing.assert_allclose(bf.gradient.values[0], 0.0, atol=1e-14)
    dl = da.delaunay_strain(f)
    assert dl.sizes["simplex"] > f.count  # a real triangulation
    np.testing.assert_allclose(dl.gradient.values[2], np.broadcast_to(gradient, dl.gradient.values[2].shape), atol=1e-10)
    np.testing.assert_allclose(dl.particle_strain.values[2], np.broadcast_to(eps, (f.count, dim, dim)), atol=1e-10)
    np.testing.assert_allclose(dl.simplex_volume.sum(), _hull_volume(f.position[0]), rtol=1e-10)
    if dim == 3:
        dev = eps - np.trace(eps) / 3 * np.eye(3)
        np.testing.assert_allclose(bf.deviatoric.values[2], np.sqrt(2 / 3 * np.sum(dev * dev)), rtol=1e-12)
    else:
        w = np.linalg.eigvalsh(eps)
        np.testing.assert_allclose(bf.deviatoric.values[2], w[1] - w[0], rtol=1e-12)


def _hull_volume(x):
    from scipy.spatial import ConvexHull

    return ConvexHull(x).volume


def test_best_fit_of_a_group_ignores_the_others():
    gradient = np.array([[0.01, 0.004], [-0.002, -0.03]])
    f = affine_frames(2, gradient, n=100)
    pos = f.position.copy()
    rng = np.random.default_rng(5)
    pos[1:, 50:] += rng.normal(scale=1e-3, size=pos[1:, 50:].shape)  # the other half moves at random
    g = da.Frames(time=f.time, position=pos, radius=f.radius)
    np.testing.assert_allclose(da.best_fit_strain(g, particles=np.arange(50)).gradient.values[2], gradient, atol=1e-13)
    with pytest.raises(ValueError, match="particles"):
        da.best_fit_strain(g, particles=[0, 1])
    with pytest.raises(ValueError, match="reference"):
        da.best_fit_strain(g, reference=np.zeros((3, 2)))


def test_closed_form_eigenvalues_match_lapack():
    from jaxdem.analysis._tensor import symmetric_eigenvalues

    rng = np.random.default_rng(9)
    for dim in (2, 3):
        a = rng.normal(size=(5000, dim, dim))
        a = a + np.swapaxes(a, -1, -2)
        a[:10] = np.eye(dim) * 3.0  # isotropic: a triple (double) root
        expected = np.linalg.eigvalsh(a)[..., ::-1]
        np.testing.assert_allclose(symmetric_eigenvalues(a), expected, atol=1e-12 * np.abs(a).max())
        np.testing.assert_allclose(jax.jit(symmetric_eigenvalues)(jnp.asarray(a)), expected, atol=1e-12 * np.abs(a).max())
