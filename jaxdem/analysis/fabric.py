"""Fabric: the orientation of the contacts (O'Sullivan 2011, §10.5-10.6).

Tensors, each contact counted once (i < j):

* contact-normal fabric (Satake 1982): phi = (1/N_c) sum_c n (x) n, tr phi = 1;
  isotropic phi = I / d; its deviator phi' = phi - I/d;
* branch-vector fabric: chi = (1/N_c) sum_c l (x) l [m^2];
* normal-force-weighted fabric: phi^f = sum_c f_n n (x) n / sum_c f_n.

Anisotropy from the second-order fabric tensor:

* 2D, Rothenburg & Bathurst (1989): the orientation density
  E(theta) = (1/2 pi) [1 + a cos 2(theta - theta_a)] has
  phi = I/2 + (a/4) [[cos 2 theta_a, sin 2 theta_a], [sin 2 theta_a, -cos 2 theta_a]],
  so a = 2 (phi_1 - phi_2) and theta_a is the major principal direction. These
  are the least-squares (Fourier) fit of E(theta) to the contact orientations
  (the histogram in the limit of small bins). The force anisotropies follow the
  same paper: mean normal force f_n(theta) = f_0 [1 + a_n cos 2(theta - theta_n)],
  mean tangential force f_t(theta) = -f_0 a_t sin 2(theta - theta_t), fitted by
  their Fourier moments with E(theta) divided out; with coaxial directions the
  stress ratio is q/p ~ (a + a_n + a_t) / 2 (stress-force-fabric relation).
* 3D, Ouadfel & Rothenburg (2001): E(n) = (1/4 pi) [1 + a_ij n_i n_j] with
  a_ij = (15/2) phi'_ij; its magnitude a = sqrt(3/2 a_ij a_ij) (for an
  axisymmetric fabric E = (1/4 pi)[1 + a (cos^2 theta - 1/3)]). The normal-force
  anisotropy a^n_ij = (15/2) dev(phi^f) - a_ij is first order in the anisotropies.
"""

from __future__ import annotations

import numpy as np

from ._tensor import deviator, in_plane_angle, namespace, principal, trace
from .frames import frames as as_frames
from .network import network_mask


def fabric_tensor(vectors, mask, weights=None):
    """sum_c w_c v_c (x) v_c / sum_c w_c over axis -2 (pure; NumPy or JAX).

    Args:
      vectors: (..., C, d) unit normals (Satake) or branch vectors.
      mask: (..., C) bool, the contacts counted.
      weights: (..., C) optional weights (e.g. normal forces).
    Returns:
      (..., d, d); zero where there is no contact.
    """
    xp = namespace(vectors, mask, weights)
    w = xp.asarray(mask, dtype=vectors.dtype) if weights is None else xp.where(mask, weights, 0.0)
    total = xp.sum(w, axis=-1)
    t = xp.swapaxes(w[..., None] * vectors, -1, -2) @ vectors  # batched matmul: sum_c w_c v_ci v_cj
    return t / xp.where(total > 0, total, 1.0)[..., None, None]


def anisotropy(phi) -> dict:
    """Fabric anisotropy of a second-order tensor (normalised by its trace).

    Returns:
      2D: ``a`` = 2 (phi_1 - phi_2) / tr phi and ``direction`` theta_a in [0, pi);
      3D: ``tensor`` a_ij = (15/2) phi'_ij / tr phi and ``a`` = sqrt(3/2 a_ij a_ij).
    """
    xp = namespace(phi)
    tr = trace(phi)
    tr = xp.where(tr > 0, tr, 1.0)
    values, vectors = principal(phi)
    if phi.shape[-1] == 2:
        return {"a": 2.0 * (values[..., 0] - values[..., 1]) / tr, "direction": in_plane_angle(vectors[..., :, 0])}
    a = 7.5 * deviator(phi) / tr[..., None, None]
    return {"tensor": a, "a": xp.sqrt(1.5 * xp.sum(a * a, axis=(-2, -1)))}


def fourier_2d(theta, mask, normal_force=None, tangential_force=None) -> dict:
    """Rothenburg-Bathurst second-order Fourier fit of 2D contact orientations and forces.

    Args:
      theta: (..., C) contact-normal angles [rad] (any of the two senses).
      mask: (..., C) bool.
      normal_force: (..., C) optional f_n.
      tangential_force: (..., C) optional f_t along t = (-sin theta, cos theta),
        of the force on the body the normal points to (needs ``normal_force``).
    Returns:
      ``a``, ``theta_a``; with forces also ``f0``, ``a_n``, ``theta_n``
      (and ``a_t``, ``theta_t``): the fitted coefficients (angles in [0, pi)).
    """
    xp = namespace(theta, mask, normal_force, tangential_force)
    m = xp.asarray(mask, dtype=theta.dtype)
    count = xp.maximum(xp.sum(m, axis=-1), 1.0)
    z = xp.exp(2j * theta)
    moment = xp.sum(m * z, axis=-1) / count  # <exp(2 i theta)> = (a/2) exp(2 i theta_a)
    out = {"a": 2.0 * xp.abs(moment), "theta_a": xp.mod(0.5 * xp.angle(moment), xp.pi)}
    if normal_force is None:
        return out
    # E(theta_c) of the fit; sums of g(theta_c) / E(theta_c) / N_c estimate integrals of g over theta
    e = (1.0 + out["a"][..., None] * xp.cos(2.0 * (theta - out["theta_a"][..., None]))) / (2.0 * xp.pi)
    w = m / (count[..., None] * e)
    f0 = xp.sum(w * normal_force, axis=-1) / (2.0 * xp.pi)
    safe = xp.where(f0 != 0, f0, 1.0)
    zn = xp.sum(w * normal_force * z, axis=-1) / (xp.pi * safe)  # a_n exp(2 i theta_n)
    out.update(f0=f0, a_n=xp.abs(zn), theta_n=xp.mod(0.5 * xp.angle(zn), xp.pi))
    if tangential_force is not None:
        zt = 1j * xp.sum(w * tangential_force * z, axis=-1) / (xp.pi * safe)  # a_t exp(2 i theta_t)
        out.update(a_t=xp.abs(zt), theta_t=xp.mod(0.5 * xp.angle(zt), xp.pi))
    return out


# ----------------------------------------------------------------------------
# host-side wrappers


def _flat(f, a):
    return a.reshape((f.frames, -1) + a.shape[3:])


def fabric(data, network: str = "all"):
    """Fabric tensors and anisotropies in each frame (contacts counted once).

    Args:
      network: ``"all"``, ``"strong"`` or ``"weak"`` contacts (strong: f_n > mean f_n).
    Returns:
      Dataset (time, i, j): ``fabric`` (Satake), ``deviator``, ``branch_fabric`` [m^2],
      and with forces ``force_fabric``; ``a`` (and ``direction`` in 2D,
      ``anisotropy`` a_ij in 3D; ``a_n`` / ``anisotropy_n`` with forces); ``contacts``.
    """
    f = as_frames(data)
    mask = _flat(f, network_mask(f, network))
    normal, branch = _flat(f, f.normal), _flat(f, f.branch)
    phi = fabric_tensor(normal, mask)
    an = anisotropy(phi)
    ij = ("time", "i", "j")
    variables = {
        "fabric": (ij, phi, "1"),
        "deviator": (ij, deviator(phi), "1"),
        "branch_fabric": (ij, fabric_tensor(branch, mask), "m^2"),
        "a": (("time",), an["a"], "1"),
        "contacts": (("time",), mask.sum(axis=1), None),
    }
    if f.dim == 2:
        variables["direction"] = (("time",), an["direction"], "rad")
    else:
        variables["anisotropy"] = (ij, an["tensor"], "1")
    if f.contact_force is not None:
        phi_f = fabric_tensor(normal, mask, _flat(f, f.normal_force))
        variables["force_fabric"] = (ij, phi_f, "1")
        if f.dim == 3:
            a_n = 7.5 * deviator(phi_f) - an["tensor"]
            variables["anisotropy_n"] = (ij, a_n, "1")
            variables["a_n"] = (("time",), np.sqrt(1.5 * np.sum(a_n * a_n, axis=(-2, -1))), "1")
    return f.dataset(variables, attrs={"measure": f"fabric ({network} contacts)"})


def orientations(f, network: str = "all"):
    """(T, C) in-plane angles of the contact normals, the (T, C) mask, and f_n, f_t if known (2D)."""
    if f.dim != 2:
        raise ValueError("contact angles and rose diagrams are 2D measures; in 3D use fabric()['anisotropy']")
    mask = _flat(f, network_mask(f, network))
    n = _flat(f, f.normal)
    theta = np.arctan2(n[..., 1], n[..., 0])
    fn = ft = None
    if f.contact_force is not None:
        fn = _flat(f, f.normal_force)
        tangent = np.stack([-n[..., 1], n[..., 0]], axis=-1)
        ft = -np.einsum("tcd,tcd->tc", _flat(f, f.contact_force), tangent)  # on j from i = minus on i from j
    return theta, mask, fn, ft


def rose(data, bins: int = 36, network: str = "all"):
    """Rose diagram of 2D contact orientations with the Rothenburg-Bathurst fit (§10.5).

    Each contact contributes both n and -n, so the density is pi-periodic and
    integrates to 1 over [0, 2 pi).

    Returns:
      Dataset: ``density`` (time, angle) [1/rad] on bin centres, ``fit`` (time, angle)
      E(theta) of the fit, ``a``, ``theta_a``; with forces ``f0`` [N], ``a_n``,
      ``theta_n``, ``a_t``, ``theta_t`` and ``mean_normal_force`` (time, angle) per bin [N].
    """
    f = as_frames(data)
    theta, mask, fn, ft = orientations(f, network)
    edges = np.linspace(0.0, 2 * np.pi, bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    both = np.concatenate([np.mod(theta, 2 * np.pi), np.mod(theta + np.pi, 2 * np.pi)], axis=1)
    which = np.clip((both / (2 * np.pi) * bins).astype(int), 0, bins - 1)
    m2 = np.concatenate([mask, mask], axis=1)
    frame = np.broadcast_to(np.arange(f.frames)[:, None], which.shape)
    hist = np.zeros((f.frames, bins))
    np.add.at(hist, (frame[m2], which[m2]), 1.0)
    count = np.maximum(m2.sum(axis=1), 1)
    fit = fourier_2d(theta, mask, fn, ft)
    variables = {
        "density": (("time", "angle"), hist / (count[:, None] * np.diff(edges)[None]), "1/rad"),
        "fit": (("time", "angle"), (1 + fit["a"][:, None] * np.cos(2 * (centres[None] - fit["theta_a"][:, None]))) / (2 * np.pi), "1/rad"),
        "a": (("time",), fit["a"], "1"),
        "theta_a": (("time",), fit["theta_a"], "rad"),
    }
    if fn is not None:
        fsum = np.zeros((f.frames, bins))
        np.add.at(fsum, (frame[m2], which[m2]), np.concatenate([fn, fn], axis=1)[m2])
        variables["mean_normal_force"] = (("time", "angle"), fsum / np.maximum(hist, 1), "N")
        variables["f0"] = (("time",), fit["f0"], "N")
        for k in ("a_n", "theta_n", "a_t", "theta_t"):
            variables[k] = (("time",), fit[k], "rad" if k.startswith("theta") else "1")
    ds = f.dataset(variables, attrs={"measure": f"contact orientations ({network} contacts)"})
    ds = ds.assign_coords(angle=centres)
    ds["angle"].attrs["units"] = "rad"
    return ds
