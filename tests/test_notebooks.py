"""The calibration notebooks (experiments/*.py) run end to end at reduced size (--quick)."""

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def notebook(name):
    if str(EXPERIMENTS) not in sys.path:
        sys.path.insert(0, str(EXPERIMENTS))
    return importlib.import_module(name)


def test_kharaz_fit_quick(tmp_path):
    s = notebook("kharaz_fit").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "kharaz_fit.png").exists() and (tmp_path / "summary.json").exists()
    assert 0.02 < s["params"]["mu"] < 0.3  # the literature value for alumina is ~0.1 (Chung & Ooi 2011)
    assert s["rms_error"]["tangential_cor"] < 0.06
    assert min(s["cma_es"]["simulations"]) > 0


def test_twin_triaxial_quick(tmp_path):
    s = notebook("twin_triaxial").main(["--quick", "--out", str(tmp_path)])
    loss = s["loss_history"]
    assert loss[-1] < loss[0]
    # a smoke test at reduced size (5 iterations): both parameters move from the factor-3-off start towards the
    # hidden values; the full-size run (docs/calibration.md) recovers them to 1e-7
    assert abs(np.log(s["params"]["E"] / 1e8)) < np.log(3) and abs(np.log(s["params"]["mu"] / 0.3)) < np.log(3)


def test_mu_sweep_quick(tmp_path):
    s = notebook("mu_sweep").main(["--quick", "--out", str(tmp_path)])
    phi = np.array(s["phi_peak_deg"])
    assert np.all(np.diff(phi) > 0), phi  # more interparticle friction, a larger peak friction angle
    assert (tmp_path / "mu_sweep.nc").exists()


def test_gradient_remedies_quick(tmp_path):
    s = notebook("gradient_remedies").main(["--quick", "--out", str(tmp_path)])
    plain = s["results"]["plain"]
    # short rollouts: the exact tangent equals the FD, and both are near the quasi-static value d ln sigma / d ln E = 1
    assert max(plain["relative_error_vs_ensemble_fd"]) < 1e-2
    np.testing.assert_allclose(plain["fd_mean"], 1.0, atol=0.1)


pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
