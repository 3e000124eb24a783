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


def rose(data, bins: int = 36, network: str = "all", polar_bins: int | None = None):
    """Rose diagram of contact orientations with its second-order fit (§10.5).

    2D: the Rothenburg-Bathurst rose below. 3D: :func:`rose_3d` (``bins``
    azimuthal and ``polar_bins`` polar bins, default ``bins // 4``).
    """
    f = as_frames(data)
    if f.dim == 3:
        return rose_3d(f, azimuth_bins=bins, polar_bins=max(bins // 4, 1) if polar_bins is None else polar_bins, network=network)
    if polar_bins is not None:
        raise ValueError("polar_bins is a 3D option; a 2D rose has one angle (bins)")
    return _rose_2d(f, bins, network)


def _rose_2d(f, bins: int, network: str):
    """Rose diagram of 2D contact orientations with the Rothenburg-Bathurst fit (§10.5).

    Each contact contributes both n and -n, so the density is pi-periodic and
    integrates to 1 over [0, 2 pi).

    Returns:
      Dataset: ``density`` (time, angle) [1/rad] on bin centres, ``fit`` (time, angle)
      E(theta) of the fit, ``a``, ``theta_a``; with forces ``f0`` [N], ``a_n``,
      ``theta_n``, ``a_t``, ``theta_t`` and ``mean_normal_force`` (time, angle) per bin [N].
    """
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


def rose_3d(data, azimuth_bins: int = 36, polar_bins: int = 9, network: str = "all"):
    """3D counterpart of the rose diagram: the orientation density E(n) on the sphere (§10.5).

    Each contact contributes n and -n, so E(n) = E(-n) and the density is
    binned on the upper hemisphere (n_z >= 0) in equal-solid-angle cells:
    ``polar_bins`` bands uniform in cos(polar angle) from the z axis (the
    axial direction of the lab tests) times ``azimuth_bins`` sectors; each cell
    subtends 2 pi / (polar_bins azimuth_bins) sr, and

        E(cell) = (contacts in the cell) / (2 N_c Omega_cell)      [1/sr],

    normalised so that E integrates to 1 over the whole sphere (isotropic:
    E = 1/(4 pi)). The fit is the second-order density of Ouadfel &
    Rothenburg (2001), E(n) = (1/4 pi) [1 + a_ij n_i n_j], with a_ij from the
    fabric tensor (:func:`anisotropy`), evaluated at the cell centres.
    ``meridian_density`` averages E over the azimuth: the density against the
    polar angle from z, the section an axisymmetric (triaxial) fabric is read
    from, E(theta) = (1/4 pi)[1 + a_zz (3 cos^2 theta - 1)/2] for a_ij
    axisymmetric about z.

    Returns:
      Dataset: ``density`` and ``fit`` (time, polar, azimuth) [1/sr] on cell
      centres (``polar`` = polar angle from +z [rad], ``azimuth`` [rad]);
      ``meridian_density``, ``meridian_fit`` (time, polar) [1/sr]; ``a`` and
      ``anisotropy`` a_ij (time, i, j); ``contacts``.
    """
    f = as_frames(data)
    if f.dim != 3:
        raise ValueError(f"rose_3d needs 3D frames, got dim = {f.dim}; use rose() in 2D")
    for name, value in (("azimuth_bins", azimuth_bins), ("polar_bins", polar_bins)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    mask = _flat(f, network_mask(f, network))
    n = _flat(f, f.normal)
    n = np.where((n[..., 2:3] < 0), -n, n)  # fold onto the upper hemisphere: E(n) = E(-n)
    cos_polar = np.clip(n[..., 2], 0.0, 1.0)
    azimuth = np.mod(np.arctan2(n[..., 1], n[..., 0]), 2 * np.pi)
    band = np.clip(((1.0 - cos_polar) * polar_bins).astype(int), 0, polar_bins - 1)  # band 0 around +z
    sector = np.clip((azimuth / (2 * np.pi) * azimuth_bins).astype(int), 0, azimuth_bins - 1)
    frame = np.broadcast_to(np.arange(f.frames)[:, None], band.shape)
    hist = np.zeros((f.frames, polar_bins, azimuth_bins))
    np.add.at(hist, (frame[mask], band[mask], sector[mask]), 1.0)
    count = np.maximum(mask.sum(axis=1), 1)
    cell = 2 * np.pi / (polar_bins * azimuth_bins)
    density = hist / (2 * count[:, None, None] * cell)
    cos_c = 1.0 - (np.arange(polar_bins) + 0.5) / polar_bins  # centre of each band in cos(polar)
    polar = np.arccos(cos_c)
    az = (np.arange(azimuth_bins) + 0.5) * 2 * np.pi / azimuth_bins
    sin_c = np.sqrt(1 - cos_c**2)
    centres = np.stack([sin_c[:, None] * np.cos(az)[None], sin_c[:, None] * np.sin(az)[None],
                        np.broadcast_to(cos_c[:, None], (polar_bins, azimuth_bins))], axis=-1)
    a_ij = anisotropy(fabric_tensor(n, mask))["tensor"]
    fit = (1 + np.einsum("pai,tij,paj->tpa", centres, a_ij, centres)) / (4 * np.pi)
    variables = {
        "density": (("time", "polar", "azimuth"), density, "1/sr"),
        "fit": (("time", "polar", "azimuth"), fit, "1/sr"),
        "meridian_density": (("time", "polar"), density.mean(axis=2), "1/sr"),
        "meridian_fit": (("time", "polar"), fit.mean(axis=2), "1/sr"),
        "anisotropy": (("time", "i", "j"), a_ij, "1"),
        "a": (("time",), np.sqrt(1.5 * np.sum(a_ij * a_ij, axis=(-2, -1))), "1"),
        "contacts": (("time",), mask.sum(axis=1), None),
    }
    ds = f.dataset(variables, attrs={"measure": f"3D contact orientations ({network} contacts)"})
    ds = ds.assign_coords(polar=polar, azimuth=az)
    ds["polar"].attrs["units"] = "rad"
    ds["azimuth"].attrs["units"] = "rad"
    return ds
