"""Differentiable calibration of contact parameters against measured curves, and batched parameter sweeps.

=====================  ============================================================
``gradients``          windowed (truncated) backpropagation, checkpointing, FD checks
``labtest``            a laboratory test as one pure, differentiable ``lax.scan``
``loss``               parameters (log, bounds), measured curves, the curve loss
``fit``                :func:`calibrate` (optax or Levenberg-Marquardt), uncertainties
``sweep``              :func:`sweep`: vmap over parameter sets and specimens, sharded
``blackbox``           :func:`cma_es` for comparison
=====================  ============================================================

See docs/calibration.md.
"""

from .blackbox import cma_es as cma_es
from .fit import CalibrationResult as CalibrationResult
from .fit import calibrate as calibrate
from .fit import jacobian_and_residual as jacobian_and_residual
from .fit import gauss_newton_covariance as gauss_newton_covariance
from .gradients import central_difference as central_difference
from .gradients import gradient_check as gradient_check
from .gradients import windowed_scan as windowed_scan
from .labtest import curves as curves
from .labtest import lab_rollout as lab_rollout
from .loss import Curve as Curve
from .loss import Parameter as Parameter
from .loss import ParameterSpace as ParameterSpace
from .loss import curve_loss as curve_loss
from .loss import objective as objective
from .loss import residuals as residuals
from .sweep import sweep as sweep
