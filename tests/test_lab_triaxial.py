"""Reduced drained triaxial test (the full one is experiments/triaxial.py): dense vs loose.

150 spheres, E/p0 = 1e4, mu = 0.5. A dense specimen (consolidated
frictionless) reaches a peak stress ratio, then softens while it dilates; a
loose one (consolidated with mu = 0.5) contracts and its stress ratio rises
without a peak (O'Sullivan 2011 §6.4, §12).
"""

import numpy as np
import pytest

from jaxdem.lab import scenes

P0, MU, STEP = 1.0e5, 0.5, 2e-5


def _triaxial(prep_friction):
    system, lab = scenes.periodic_specimen(n=150, dim=3, seed=0, fraction=0.25, young=1e9, friction=MU)
    lab, _ = scenes.consolidate(system, lab, P0, friction=prep_friction, max_rate=2 * STEP / float(system.dt), record_every=250, max_steps=100_000)
    return scenes.drained_triaxial(system, lab, STEP / float(system.dt), 0.035, confining=P0, record_every=250)[1]


@pytest.fixture(scope="module")
def dense():
    return _triaxial(0.0)


@pytest.fixture(scope="module")
def loose():
    return _triaxial(MU)


def test_dense_specimen_peaks_softens_and_dilates(dense):
    ratio, ev = dense.stress_ratio.values, dense.volumetric_strain.values
    peak = int(ratio.argmax())
    assert 0 < peak < len(ratio) - 3  # a peak inside the test ...
    assert ratio[-1] < 0.95 * ratio[peak]  # ... then softening
    assert ev[-1] < ev.max() - 2e-3 and ev[-1] < 0  # dilation after the initial contraction


def test_loose_specimen_contracts_without_peak(dense, loose):
    assert float(loose.void_ratio[0]) > float(dense.void_ratio[0]) + 0.05
    ratio, ev = loose.stress_ratio.values, loose.volumetric_strain.values
    assert ratio[-1] >= 0.95 * ratio.max()  # no peak
    assert ev[-1] > 0 and ev[-1] >= ev.max() - 1e-3  # contraction throughout
    lateral = loose.stress.values[1:, :2, :2].diagonal(axis1=1, axis2=2)
    np.testing.assert_allclose(lateral, P0, rtol=0.01)  # drained: the servo holds the cell pressure
