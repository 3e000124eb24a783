"""Strain from particle displacements (O'Sullivan 2011, §9.5).

Both methods estimate the displacement gradient L_ij = du_i / dX_j between a
reference frame (positions X) and each frame (x = X + u); strain is its
symmetric part with **compression positive** (as the stresses of
:mod:`jaxdem.analysis.stress`):

    eps = -(L + L^T) / 2,      omega = (L - L^T) / 2 (rigid rotation)

small-strain measures, so eps is exact for the imposed gradient but is not
the Green-Lagrange strain at large deformation.

* Best fit (§9.5.2, Cundall's least-squares approach): the uniform gradient
  minimising sum_p |u'_p - L X'_p|^2 over a group of particles, primes
  meaning deviations from the group's mean,
      L = (sum u' (x) X') (sum X' (x) X')^{-1}.
* Spatial discretisation (§9.5.3, Bagi 1996): Delaunay triangles (2D) or
  tetrahedra (3D) of the reference particle centres (``scipy.spatial``);
  in each simplex the displacement is interpolated linearly, so with edge
  vectors E (rows X_a - X_0) and their displacements U, L = (E^{-1} U)^T.
  Particle values are the volume-weighted mean over the simplices that share
  the particle.

Invariants: volumetric eps_v = tr eps (positive = contraction; second-order
accurate: at constant volume with 8 % axial strain it reads -0.6 %, so the
exact volume ratio J = det(I + L) is returned as well, 1 - J being the finite
volumetric strain); deviatoric
eps_q = sqrt(2/3 e:e) in 3D (conjugate to q), eps_1 - eps_2 in 2D (the
largest engineering shear strain, conjugate to q = (s1 - s2)/2 up to 2).
Positions must be unwrapped (no periodic jumps) between the frames compared.
"""

from __future__ import annotations

import numpy as np

from ._tensor import deviator, namespace, symmetric, symmetric_eigenvalues, trace
from .frames import frames as as_frames


def best_fit_gradient(reference, current, mask=None):
    """Least-squares uniform displacement gradient of a group of points.

    Args:
      reference: (..., P, d) reference positions X.
      current: (..., P, d) current positions x.
      mask: (..., P) bool, the points of the group (default all).
    Returns:
      (..., d, d) L with L_ij = du_i / dX_j.
    """
    xp = namespace(reference, current, mask)
    w = xp.ones(current.shape[:-1]) if mask is None else xp.asarray(mask, dtype=current.dtype)
    w = w[..., None]
    n = xp.sum(w, axis=-2, keepdims=True)
    u = current - reference
    xr = reference - xp.sum(w * reference, axis=-2, keepdims=True) / n
    ur = u - xp.sum(w * u, axis=-2, keepdims=True) / n
    a = xp.swapaxes(w * ur, -1, -2) @ xr  # sum_p w u'_i X'_j
    b = xp.swapaxes(w * xr, -1, -2) @ xr
    return xp.swapaxes(xp.linalg.solve(b, xp.swapaxes(a, -1, -2)), -1, -2)


def strain_of(gradient):
    """Small strain, compression positive: eps = -(L + L^T)/2."""
    return -symmetric(gradient)


def strain_invariants(eps) -> dict:
    """``volumetric`` tr eps, ``deviatoric`` (see module docstring), ``principal`` (descending)."""
    xp = namespace(eps)
    values = symmetric_eigenvalues(eps)  # eps is symmetric; descending
    if eps.shape[-1] == 2:
        dev = values[..., 0] - values[..., 1]
    else:
        e = deviator(eps)
        dev = xp.sqrt(2.0 / 3.0 * xp.sum(e * e, axis=(-2, -1)))
    return {"volumetric": trace(eps), "deviatoric": dev, "principal": values}


def _reference(f, reference) -> np.ndarray:
    if np.ndim(reference) == 0:
        return f.position[int(reference)]
    ref = np.asarray(reference, dtype=float)
    if ref.shape != f.position.shape[1:]:
        raise ValueError(f"reference must be a frame index or positions of shape {f.position.shape[1:]}; got {ref.shape}")
    return ref


def _group(f, particles) -> np.ndarray:
    if particles is None:
        return np.arange(f.count)
    particles = np.asarray(particles)
    return np.flatnonzero(particles) if particles.dtype == bool else particles


def _strain_variables(f, gradient, lead) -> dict:
    eps = strain_of(gradient)
    inv = strain_invariants(eps)
    omega = 0.5 * (gradient - np.swapaxes(gradient, -1, -2))
    return {
        "gradient": (lead + ("i", "j"), gradient, "1"),
        "strain": (lead + ("i", "j"), eps, "1"),
        "rotation": (lead + ("i", "j"), omega, "rad"),
        "volumetric": (lead, inv["volumetric"], "1"),
        "jacobian": (lead, np.linalg.det(np.eye(f.dim) + gradient), "1"),
        "deviatoric": (lead, inv["deviatoric"], "1"),
        "principal": (lead + ("principal",), inv["principal"], "1"),
    }


def best_fit_strain(data, reference=0, particles=None):
    """Best-fit (least-squares) strain of a group of particles in every frame (§9.5.2).

    Args:
      data: anything :func:`~jaxdem.analysis.frames` reads (positions are enough).
      reference: index of the reference frame, or (N, dim) reference positions.
      particles: indices or a boolean mask of the group (default: all).
    Returns:
      Dataset: ``gradient``, ``strain``, ``rotation`` (time, i, j), ``volumetric``,
      ``deviatoric``, ``jacobian`` J = det(I + L) (time), ``principal`` (time, principal).
    """
    f = as_frames(data)
    group = _group(f, particles)
    if len(group) < f.dim + 1:
        raise ValueError(f"particles: a best fit needs at least dim + 1 = {f.dim + 1} particles; got {len(group)}")
    ref = _reference(f, reference)[group]
    grad = best_fit_gradient(np.broadcast_to(ref, (f.frames,) + ref.shape), f.position[:, group])
    ds = f.dataset(_strain_variables(f, grad, ("time",)), attrs={"measure": "best-fit strain", "convention": "compression positive"})
    return ds.assign_coords(principal=np.arange(1, f.dim + 1))


def delaunay_strain(data, reference=0, particles=None, min_quality: float = 1e-6):
    """Strain in each Delaunay simplex of the reference centres, and per particle (§9.5.3).

    Args:
      reference: index of the reference frame, or (N, dim) positions.
      particles: indices or mask of the particles to triangulate (default all;
        leave out rattlers or boundary layers as needed).
      min_quality: simplices with volume / (mean edge)^dim below this are dropped
        (flat slivers on the hull or in a lattice).
    Returns:
      Dataset with, per simplex, ``gradient``/``strain``/``rotation`` (time, simplex, i, j),
      ``volumetric``, ``deviatoric``, ``principal``; ``vertices`` (simplex, vertex) particle
      indices; ``simplex_volume`` and ``centroid`` in the reference; and per particle
      ``particle_strain`` (time, particle, i, j), ``particle_volumetric``, ``particle_deviatoric``
      (NaN for particles in no simplex).
    """
    from scipy.sparse import csr_matrix
    from scipy.spatial import Delaunay

    f = as_frames(data)
    group = _group(f, particles)
    ref = _reference(f, reference)
    tri = Delaunay(ref[group])
    simplices = group[tri.simplices]
    edges = ref[simplices[:, 1:]] - ref[simplices[:, :1]]  # (S, d, d), rows = edges
    det = np.linalg.det(edges)
    scale = np.mean(np.linalg.norm(edges, axis=-1), axis=-1)
    keep = np.abs(det) > min_quality * scale ** f.dim
    simplices, edges, det = simplices[keep], edges[keep], det[keep]
    u = f.position - ref[None]
    du = u[:, simplices[:, 1:]] - u[:, simplices[:, :1]]  # (T, S, d, d)
    grad = np.swapaxes(np.linalg.inv(edges)[None] @ du, -1, -2)
    volume = np.abs(det) / (2.0 if f.dim == 2 else 6.0)
    variables = _strain_variables(f, grad, ("time", "simplex"))
    variables["vertices"] = (("simplex", "vertex"), simplices, None)
    variables["simplex_volume"] = (("simplex",), volume, "m^2" if f.dim == 2 else "m^3")
    variables["centroid"] = (("simplex", "spatial"), ref[simplices].mean(axis=1), "m")
    # particle values: volume-weighted mean over the simplices sharing the particle
    s = len(simplices)
    incidence = csr_matrix((np.repeat(volume, f.dim + 1), (simplices.ravel(), np.repeat(np.arange(s), f.dim + 1))), shape=(f.count, s))
    weight = np.asarray(incidence.sum(axis=1)).ravel()
    flat = np.moveaxis(grad, 1, 0).reshape(s, -1)
    covered = weight > 0
    pgrad = (incidence @ flat).reshape((f.count, f.frames, f.dim, f.dim)) / np.where(covered, weight, 1.0)[:, None, None, None]
    pgrad = np.moveaxis(pgrad, 0, 1)
    pvars = _strain_variables(f, pgrad, ("time", "particle"))
    for key in ("strain", "volumetric", "deviatoric"):
        dims, value, units = pvars[key]
        mask = covered.reshape((1, -1) + (1,) * (value.ndim - 2))
        variables[f"particle_{key}"] = (dims, np.where(mask, value, np.nan), units)
    ds = f.dataset(variables, attrs={"measure": "Delaunay strain", "convention": "compression positive"})
    return ds.assign_coords(principal=np.arange(1, f.dim + 1))
