"""Stress of a granular sample from its contact forces (O'Sullivan 2011, §9.4).

Sign convention: **compression is positive** (the geomechanics convention,
O'Sullivan §1.5). With f^c the force on a body at contact c and l^c the
vector from that body's reference point to the point where f^c acts,

    sigma_ij = -(1/V) sum_c f^c_i l^c_j                               (love_weber)

* one particle p (§9.4.2): l^c = x^c - x^p, the arm to the contact point,
  V = V_p (particle stress);
* a region (§9.4.3, Love-Weber): the volume-weighted sum of the particle
  stresses of the particles whose centres lie in it. For a contact between
  two such particles the two arms add up to the branch vector, so the
  interior part is the familiar sigma = -(1/V) sum_{i<j} f_{i<-j} (x) (x_j - x_i)
  = (1/V) sum_{i<j} f_{j<-i} (x) l_{ij};
* the boundary (§9.4.1): sigma = (1/V) sum_w F^w (x) x^w with F^w the force the
  particles exert on wall w and x^w the foot of the wall plane measured from
  the box centre (exact for the normal stresses and for uniform tractions).

The tensor is returned as computed (it is symmetric only in equilibrium);
invariants use its symmetric part. In 3D: p = tr sigma / 3,
q = sqrt(3/2 s:s) (s the deviator), Lode angle theta with
cos 3 theta = (3 sqrt 3 / 2) J3 / J2^{3/2} (0 in triaxial compression, 60 deg in
extension), b = (s2 - s3)/(s1 - s3). In 2D (the in-plane state, O'Sullivan's
biaxial convention): p = (s1 + s2)/2, q = (s1 - s2)/2, and q/p = sin(phi_mob).
In 2D without a thickness the volume is an area and stresses are forces per
unit length (N/m).

The kernels (:func:`love_weber`, :func:`invariants`) are pure and take NumPy
or JAX arrays (usable under ``jit``, e.g. for a stress servo); the wrappers
read :class:`~jaxdem.analysis.frames.Frames` and return xarray Datasets.
"""

from __future__ import annotations

import numpy as np

from ._tensor import deviator, in_plane_angle, namespace, principal, symmetric, trace
from .frames import frames as as_frames


def love_weber(force, lever, mask, volume):
    """sigma_ij = -(1/V) sum_c f_i l_j over the contacts c on the second-to-last axis.

    Args:
      force: (..., C, dim) force on the body at whose reference point ``lever`` starts [N].
      lever: (..., C, dim) vector from that point to where the force acts [m]
        (the branch vector x_j - x_i for f = the force on i from j).
      mask: (..., C) bool, the contacts to include.
      volume: (...) or scalar, the volume [m^3] (an area [m^2] in 2D).
    Returns:
      (..., dim, dim) stress, compression positive.
    """
    xp = namespace(force, lever, mask, volume)
    f = xp.where(mask[..., None], force, 0.0)
    return -(xp.swapaxes(f, -1, -2) @ lever) / xp.asarray(volume)[..., None, None]  # batched matmul: sum_c f_ci l_cj


def invariants(sigma) -> dict:
    """p, q, q/p, principal values and directions (and the Lode angle and b in 3D).

    Args:
      sigma: (..., d, d), compression positive.
    Returns:
      dict of arrays: ``p``, ``q``, ``ratio`` (q/p), ``principal`` (..., d)
      descending, ``direction`` (..., d, d) (column k for value k); in 2D
      ``angle``: angle of the major principal direction from x in [0, pi);
      in 3D ``lode`` (rad, in [0, pi/3]) and ``b``.
    """
    xp = namespace(sigma)
    values, vectors = principal(sigma)
    d = sigma.shape[-1]
    s = deviator(symmetric(sigma))
    if d == 2:
        p = 0.5 * (values[..., 0] + values[..., 1])
        q = 0.5 * (values[..., 0] - values[..., 1])
        extra = {"angle": in_plane_angle(vectors[..., :, 0])}
    else:
        p = trace(sigma) / 3.0
        j2 = 0.5 * xp.sum(s * s, axis=(-2, -1))
        q = xp.sqrt(3.0 * j2)
        j3 = xp.linalg.det(s)
        # an isotropic state (deviator at round-off level) has no Lode angle; report 0
        scale = xp.max(xp.abs(values), axis=-1)
        shear = q > 1e-9 * scale
        safe = xp.where(shear, j2, 1.0)
        c3 = xp.clip(1.5 * xp.sqrt(3.0) * j3 / safe**1.5, -1.0, 1.0)
        spread = values[..., 0] - values[..., 2]
        extra = {
            "lode": xp.where(shear, xp.arccos(c3) / 3.0, 0.0),
            "b": xp.where(shear, (values[..., 1] - values[..., 2]) / xp.where(shear, spread, 1.0), 0.0),
        }
    ratio = xp.where(p != 0, q / xp.where(p != 0, p, 1.0), 0.0)
    return {"p": p, "q": q, "ratio": ratio, "principal": values, "direction": vectors, **extra}


# ----------------------------------------------------------------------------
# host-side wrappers on Frames


def _moments(f, walls: bool = True) -> np.ndarray:
    """(T, N, d, d) V_p sigma^p: each particle's sum -f (x) (x^c - x^p) over its contacts."""
    f._need_forces()
    lever = f.arm[..., None] * f.normal
    m = love_weber(np.asarray(f.contact_force, dtype=float), lever, f.in_contact, 1.0)
    if walls and f.has_walls:
        if f.wall_contact_force is None:
            raise ValueError("wall contacts have no forces: record 'contacts' with the walls present")
        m = m + love_weber(np.asarray(f.wall_contact_force, dtype=float), f.wall_lever, f.wall_in_contact, 1.0)
    return m


def stress_dataset(f, sigma, name: str = "stress", lead: tuple = ("time",), attrs: dict | None = None):
    """A stress tensor and its invariants as a Dataset (dims ``lead`` + i, j)."""
    inv = invariants(sigma)
    u = f.stress_units
    variables = {
        name: (lead + ("i", "j"), sigma, u),
        "p": (lead, inv["p"], u),
        "q": (lead, inv["q"], u),
        "ratio": (lead, inv["ratio"], "1"),
        "principal": (lead + ("principal",), inv["principal"], u),
        "direction": (lead + ("spatial", "principal"), inv["direction"], "1"),
    }
    if f.dim == 2:
        variables["angle"] = (lead, inv["angle"], "rad")
    else:
        variables.update(lode=(lead, inv["lode"], "rad"), b=(lead, inv["b"], "1"))
    ds = f.dataset(variables, attrs={"convention": "compression positive", **(attrs or {})})
    return ds.assign_coords(principal=np.arange(1, f.dim + 1))


def particle_stress(data, walls: bool = True):
    """Stress in each particle, sigma^p = -(1/V_p) sum_c f^c (x) (x^c - x^p) (§9.4.2).

    Returns:
      Dataset with ``stress`` (time, particle, i, j) and its invariants per particle.
    """
    f = as_frames(data)
    sigma = _moments(f, walls) / f.particle_volume[None, :, None, None]
    return stress_dataset(f, sigma, lead=("time", "particle"), attrs={"measure": "particle stress"})


def _region_volume(f, region, volume):
    if volume is not None:
        return np.broadcast_to(np.asarray(volume, dtype=float), (f.frames,)), "given"
    if region is not None:
        lower, upper = (np.broadcast_to(np.asarray(b, dtype=float), (f.frames, f.dim)) for b in region)
        return f.measure(upper - lower), "region box"
    lower, upper = f.box()
    return f.measure(upper - lower), "wall box"


def inside(f, region) -> np.ndarray:
    """(T, N) bool: particle centre in the box region (lower, upper), (dim,) or (T, dim) each."""
    if region is None:
        return np.ones((f.frames, f.count), bool)
    lower, upper = (np.broadcast_to(np.asarray(b, dtype=float), (f.frames, f.dim))[:, None] for b in region)
    if np.any(upper <= lower):
        raise ValueError("region: upper must exceed lower on every axis")
    return np.all((f.position >= lower) & (f.position < upper), axis=-1)


def stress(data, region=None, volume=None, walls: bool = True):
    """Average (Love-Weber) stress of the sample or of a box region (§9.4.3).

    sigma = (1/V) sum_{p in region} V_p sigma^p, the particles chosen by their
    centres. Over the whole sample with ``walls=True`` this is the stress
    carried by the particles including their wall contacts; with
    ``walls=False`` only particle-particle contacts count.

    Args:
      data: anything :func:`~jaxdem.analysis.frames` reads.
      region: ``(lower, upper)`` corners of a box, (dim,) or (T, dim); default the whole sample.
      volume: V [m^3] (area in 2D), scalar or (T,); default the region's box, or
        the box bounded by the walls.
      walls: include particle-wall contacts.
    Returns:
      Dataset: ``stress`` (time, i, j), ``p``, ``q``, ``ratio``, ``principal``,
      ``direction`` (+ ``lode``, ``b`` in 3D, ``angle`` in 2D), ``volume``.
    """
    f = as_frames(data)
    vol, source = _region_volume(f, region, volume)
    m = _moments(f, walls)
    sel = inside(f, region)
    sigma = np.einsum("tn,tnij->tij", sel.astype(float), m) / vol[:, None, None]
    ds = stress_dataset(f, sigma, attrs={"measure": "Love-Weber average stress", "volume_from": source})
    ds["volume"] = f.dataset({"volume": (("time",), vol, f.volume_units)})["volume"]
    return ds


def boundary_stress(data, volume=None, at_contacts: bool = False):
    """Stress from the forces on the walls, sigma = (1/V) sum F (x) x over the boundary (§9.4.1).

    Default (``at_contacts=False``): one term per wall, F^w the force of the
    particles on wall w (``wall_force`` if recorded, else the sum of the wall
    contact forces) at x^w = n^w (n^w . (p^w - c)), the foot of the plane seen
    from the box centre c: what a laboratory measures (for a box,
    sigma_xx = (F_left + F_right) / (2 A_x), the mean wall pressure). It leaves
    out the moment of the wall friction forces about the box centre.
    ``at_contacts=True`` sums every wall contact at its contact point x^c:
    sigma = -(1/V) sum_c f^c (x) (x^c - c) with f^c the force on the particle,
    the exact boundary integral (equal to the Love-Weber average stress in
    static equilibrium, rough walls included).

    Args:
      volume: V, scalar or (T,); default the box bounded by the walls.
    Returns:
      Dataset like :func:`stress`.
    """
    f = as_frames(data)
    lower, upper = f.box()
    centre = 0.5 * (lower + upper)
    vol = f.measure(upper - lower) if volume is None else np.broadcast_to(np.asarray(volume, dtype=float), (f.frames,))
    if at_contacts:
        if f.wall_contact_force is None:
            raise ValueError("at_contacts=True needs the wall contacts: record 'contacts'")
        point = f.position[:, :, None, :] + f.wall_lever - centre[:, None, None, :]
        t = f.frames
        sigma = love_weber(np.asarray(f.wall_contact_force, dtype=float).reshape(t, -1, f.dim), point.reshape(t, -1, f.dim),
                           f.wall_in_contact.reshape(t, -1), vol)
        how = "boundary stress from wall contact forces at their contact points"
    else:
        if f.wall_force is not None:
            wall_force = np.asarray(f.wall_force, dtype=float)
        elif f.wall_contact_force is not None:
            wall_force = -np.sum(np.where(f.wall_in_contact[..., None], f.wall_contact_force, 0.0), axis=1)
        else:
            raise ValueError("no wall forces: record 'wall_force' or 'contacts'")
        n = f.wall_normal[None]
        foot = n * np.sum((f.wall_points() - centre[:, None]) * n, axis=-1, keepdims=True)
        sigma = love_weber(-wall_force, foot, np.ones(wall_force.shape[:2], bool), vol)
        how = "boundary stress from the total wall forces"
    ds = stress_dataset(f, sigma, attrs={"measure": how})
    ds["volume"] = f.dataset({"volume": (("time",), vol, f.volume_units)})["volume"]
    return ds
