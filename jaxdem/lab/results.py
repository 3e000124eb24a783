"""Records of a controlled test -> an xarray Dataset: the stress path and the deformation.

Conventions: compression positive; strains are logarithmic (natural) strains
of the cell or box, eps_a = -ln(h_aa / h_aa,0) on axis a (the axial axis is
the last one), eps_v = -ln(V / V_0); the engineering shear strain is
gamma = h[0, -1] / h[-1, -1] - its initial value. p = tr(sigma)/dim; q as in
:func:`jaxdem.lab.stress.invariants`. Void ratio e = V / V_s - 1 (V_s the
solid volume, disk areas in 2D). Coordination number Z = 2 N_c / N (all
particles, rattlers included). The inertial number uses the mean diameter,
the density the dynamics sees (after any density scaling) and the current p.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from .packing import solid_volume
from .quasistatic import inertial_number, particle_density
from .stress import invariants


def to_dataset(records: dict, state, reference_shape=None, name: str = "test") -> xr.Dataset:
    """Build the Dataset from :func:`jaxdem.lab.run_stages` records.

    Args:
      records: the records (host arrays with a leading time axis).
      state: the final :class:`~jaxdem.State` (radii, masses).
      reference_shape: (dim, dim) cell/box shape at zero strain; default the first record's.
    """
    h = np.asarray(records["shape"])
    dim = h.shape[-1]
    h0 = h[0] if reference_shape is None else np.asarray(reference_shape)
    diag, diag0 = np.diagonal(h, axis1=1, axis2=2), np.diagonal(h0)
    volume = np.prod(diag, axis=1)
    strain = -np.log(diag / diag0)
    sigma = np.asarray(records["stress"])
    inv = invariants(sigma)
    p, q, principal = (np.asarray(a) for a in inv)
    radius = np.asarray(state.radius)
    vs = solid_volume(radius, dim)
    lg = np.asarray(records["velocity_gradient"])
    d = 0.5 * (lg + np.swapaxes(lg, 1, 2))
    ev = np.linalg.eigvalsh(d)
    rate = ev[:, -1] - ev[:, 0]
    axes = ["x", "y", "z"][:dim]
    data = {
        "p": ("time", p, "Pa", "mean stress tr(sigma)/dim"),
        "q": ("time", q, "Pa", "deviator stress (3D: sqrt(3/2 s:s); 2D: sigma_1 - sigma_2)"),
        "stress_ratio": ("time", np.where(p > 0, q / np.where(p > 0, p, 1), np.nan), "1", "q / p"),
        "axial_strain": ("time", strain[:, -1], "1", "-ln(h_aa / h_aa0) on the last axis (compression positive)"),
        "volumetric_strain": ("time", -np.log(volume / np.prod(diag0)), "1", "-ln(V / V0) (compression positive)"),
        "shear_strain": ("time", h[:, 0, -1] / h[:, -1, -1] - h0[0, -1] / h0[-1, -1], "1", "engineering shear h[0,-1]/h[-1,-1]"),
        "void_ratio": ("time", volume / vs - 1.0, "1", "V / V_s - 1"),
        "coordination": ("time", 2.0 * np.asarray(records["contacts"]) / len(radius), "1", "2 N_c / N"),
        "unbalanced_force_ratio": ("time", np.asarray(records["unbalanced"]), "1", "mean |net force| / mean |contact force|"),
        "inertial_number": ("time", inertial_number(rate, 2 * radius.mean(), particle_density(state), p), "1", "gamma_dot d sqrt(rho / p)"),
        "stage": ("time", np.asarray(records.get("stage", np.zeros(len(p), int))), "1", "stage index"),
    }
    variables = {k: xr.Variable(dims, v, attrs={"units": u, "long_name": ln}) for k, (dims, v, u, ln) in data.items()}
    for i in range(dim):
        variables[f"sigma_{i + 1}"] = xr.Variable("time", principal[:, i], attrs={"units": "Pa", "long_name": f"principal stress {i + 1} (largest first)"})
    variables["stress"] = xr.Variable(("time", "i", "j"), sigma, attrs={"units": "Pa", "long_name": "stress the servo used (Love-Weber in a cell, boundary in a box)"})
    variables["contact_stress"] = xr.Variable(("time", "i", "j"), np.asarray(records["contact_stress"]), attrs={"units": "Pa", "long_name": "Love-Weber stress"})
    variables["kinetic_stress"] = xr.Variable(("time", "i", "j"), np.asarray(records["kinetic_stress"]), attrs={"units": "Pa", "long_name": "(1/V) sum m v' v'"})
    variables["strain"] = xr.Variable(("time", "i"), strain, attrs={"units": "1", "long_name": "log strain per axis"})
    variables["cell"] = xr.Variable(("time", "i", "j"), h, attrs={"units": "m", "long_name": "cell (box) shape"})
    coords = {"time": xr.Variable("time", np.asarray(records["time"]), attrs={"units": "s"}), "i": axes, "j": axes}
    return xr.Dataset(variables, coords=coords, attrs={"test": name, "convention": "compression positive"})
