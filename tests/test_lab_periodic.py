"""Controlled tests on a small random periodic specimen: constant volume, oedometric, simple shear."""

import numpy as np
import pytest

from jaxdem.lab import scenes

P0 = 1.0e5


@pytest.fixture(scope="module")
def consolidated():
    system, lab = scenes.periodic_specimen(n=100, dim=3, seed=2, fraction=0.25, young=1e8, friction=0.3)
    sizes = _list_sizes(lab)
    lab, rec = scenes.consolidate(system, lab, P0, max_rate=20.0, record_every=200, max_steps=60_000)
    return system, lab, rec, sizes


def _list_sizes(lab):
    nb = lab.sim.neighbours
    return nb.idx.shape[1], nb.pairs.capacity


def test_consolidation_reaches_the_target_in_equilibrium(consolidated):
    _, lab, rec, sizes = consolidated
    np.testing.assert_allclose(np.diagonal(rec["stress"][-1]), P0, rtol=0.01)
    assert rec["unbalanced"][-1] < 0.01
    assert 2 * rec["contacts"][-1] / lab.sim.state.count > 4.0  # a jammed, load-bearing packing
    # the specimen's list was sized for its consolidated state (DENSE_FRACTION): no reallocation on the way,
    # so one compiled chunk served the whole consolidation
    assert _list_sizes(lab) == sizes


def test_constant_volume_shearing_keeps_the_volume_and_gives_an_undrained_path(consolidated):
    system, lab, _, _ = consolidated
    lab, ds = scenes.constant_volume(system, lab, 3e-5 / float(system.dt), 0.03, record_every=200)
    assert np.abs(ds.volumetric_strain.values).max() < 1e-6
    assert float(ds.axial_strain[-1]) == pytest.approx(0.03, rel=0.05)
    assert float(ds.q[-1]) > 0.2 * P0  # deviator builds up
    assert abs(float(ds.p[-1]) - float(ds.p[0])) > 0.02 * P0  # p moves: the undrained path is not vertical


def test_oedometric_compression_keeps_the_lateral_strains_zero(consolidated):
    system, lab, _, _ = consolidated
    lab, ds = scenes.oedometric(system, lab, 3e-5 / float(system.dt), 0.01, record_every=200)
    np.testing.assert_allclose(ds.strain.values[:, :2], 0.0, atol=1e-14)
    sigma = ds.stress.values
    k0 = sigma[-1, 0, 0] / sigma[-1, 2, 2]
    assert sigma[-1, 2, 2] > 1.3 * P0 and 0.2 < k0 < 1.0


def test_simple_shear_holds_the_normal_stress(consolidated):
    system, lab, _, _ = consolidated
    t0, rate = float(lab.sim.time), 3e-5 / float(system.dt)
    lab, ds = scenes.simple_shear(system, lab, rate, 0.05, normal_stress=P0, record_every=200)
    sigma = ds.stress.values
    np.testing.assert_allclose(sigma[1:, 2, 2], P0, rtol=0.01)
    # the shear strain is the imposed rate times the time (the normal strain changes h_zz; gamma = h_xz / h_zz
    # integrates gamma_dot exactly only at constant h_zz, so allow its small variation)
    assert float(ds.shear_strain[-1]) == pytest.approx(rate * (float(ds.time[-1]) - t0), rel=0.02)
    assert float(ds.shear_strain[-1]) >= 0.05
    assert np.mean(-sigma[-5:, 0, 2]) > 0.1 * P0  # shear stress mobilised (sign: compression-positive convention)
    np.testing.assert_allclose(ds.strain.values[:, :2], 0.0, atol=1e-14)


def test_two_dimensional_biaxial_test_in_a_periodic_cell():
    """2D (spheres moving in the plane; stress per unit length, N/m): consolidation, then a drained
    biaxial test with the lateral stress held by the servo."""
    p0 = 200.0
    system, lab = scenes.periodic_specimen(n=60, dim=2, seed=3, fraction=0.4, young=1e9, friction=0.5)
    lab, _ = scenes.consolidate(system, lab, p0, max_rate=2e-5 / float(system.dt), record_every=200, max_steps=60_000)
    lab, ds = scenes.drained_triaxial(system, lab, 2e-5 / float(system.dt), 0.01, confining=p0, record_every=250)
    np.testing.assert_allclose(ds.stress.values[1:, 0, 0], p0, rtol=0.01)
    assert float(ds.q[-1]) > 0.2 * p0 and float(ds.axial_strain[-1]) == pytest.approx(0.01, rel=0.05)
    assert ds.sizes["i"] == 2 and np.isfinite(ds.void_ratio.values).all()
