"""Packing: coordination numbers, rattlers, porosity and void ratio (O'Sullivan 2011, §10.2).

* Coordination number Z = 2 N_c / N (particle-particle contacts, each counted once).
* Rattlers (§10.2): particles that carry no load in a stable packing. A
  particle with fewer than ``dim + 1`` contacts cannot be in stable
  equilibrium, so it is removed, which may leave its neighbours with too few
  contacts; the removal is repeated until no particle changes (Thornton 2000).
  Wall contacts count as supports. The mechanical coordination number is
  Z_m = 2 N_c' / N' over the N' remaining particles and their N_c' contacts.
* Porosity n = V_void / V and void ratio e = n / (1 - n) of the box bounded by
  the walls, of a given box, or of each cell of a grid in it. Particles that
  span a cell boundary are clipped to it: exactly in 2D (disk-rectangle area
  from the primitive of sqrt(r^2 - u^2), split where the circle crosses the
  rectangle's edges), and in 3D exactly for a sphere cut by one face (a
  spherical cap) and otherwise by integrating an exact cross-section area
  (circular segment at a box edge, disk-rectangle at a corner) along an axis
  with Gauss-Legendre quadrature on the pieces between the points where the
  section circle meets an edge or a corner (smooth pieces; error ~1e-7 of a
  particle's volume in the tests). 2D
  porosity is an area fraction (disks), whatever the particles' thickness.
"""

from __future__ import annotations

import itertools

import numpy as np

from .frames import frames as as_frames


def rattlers(in_contact, neighbour, wall_contacts, dim: int, min_contacts: int | None = None) -> np.ndarray:
    """(T, N) bool rattler mask by iterative removal (pure NumPy/JAX-free host loop).

    Args:
      in_contact: (T, N, K) bool contact slots (each pair in both rows).
      neighbour: (T, N, K) int neighbour index of each slot (any value where not in contact).
      wall_contacts: (T, N) number of wall contacts of each particle.
      min_contacts: contacts needed to stay (default dim + 1).
    """
    need = dim + 1 if min_contacts is None else int(min_contacts)
    t = np.arange(in_contact.shape[0])[:, None, None]
    active = np.ones(in_contact.shape[:2], bool)
    while True:
        count = np.sum(in_contact & active[t, neighbour], axis=2) + wall_contacts
        new = active & (count >= need)
        if np.array_equal(new, active):
            return ~active
        active = new


def coordination(data, walls: bool = True, min_contacts: int | None = None):
    """Coordination numbers and rattlers in each frame.

    Args:
      walls: count wall contacts as supports when finding rattlers.
      min_contacts: contacts a particle needs to carry load (default dim + 1).
    Returns:
      Dataset: ``contacts`` (time, particle) particle contacts per particle,
      ``wall_contacts`` (time, particle), ``rattler`` (time, particle) bool,
      ``Z`` = 2 N_c / N, ``Z_mechanical`` (time), ``rattlers`` (number), ``contact_count`` N_c.
    """
    f = as_frames(data)
    c = f.in_contact
    per = c.sum(axis=2)
    wall = f.wall_in_contact.sum(axis=2)
    rat = rattlers(c, f.neighbour, wall if walls else 0, f.dim, min_contacts)
    keep = ~rat
    kept_contacts = np.sum(c & keep[:, :, None] & f.gather(keep), axis=(1, 2))  # each pair twice
    n_keep = keep.sum(axis=1)
    return f.dataset({
        "contacts": (("time", "particle"), per, None),
        "wall_contacts": (("time", "particle"), wall, None),
        "rattler": (("time", "particle"), rat, None),
        "Z": (("time",), per.sum(axis=1) / f.count, "1"),
        "Z_mechanical": (("time",), kept_contacts / np.maximum(n_keep, 1), "1"),
        "rattlers": (("time",), rat.sum(axis=1), None),
        "contact_count": (("time",), f.unique.sum(axis=(1, 2)), None),
    }, attrs={"measure": "coordination", "rattler_rule": f"fewer than {f.dim + 1 if min_contacts is None else min_contacts} contacts, removed iteratively"})


# ----------------------------------------------------------------------------
# clipped particle volumes


def _primitive(u, r):
    """int_0^u sqrt(r^2 - s^2) ds for |u| <= r."""
    u = np.clip(u, -r, r)
    safe = np.where(r > 0, r, 1.0)
    return 0.5 * (u * np.sqrt(np.maximum(r * r - u * u, 0.0)) + r * r * np.arcsin(np.clip(u / safe, -1.0, 1.0)))


def disk_in_rectangle(xc, yc, r, x0, x1, y0, y1):
    """Exact area of the disk (xc, yc, r) inside [x0, x1] x [y0, y1] (broadcasting arrays).

    Integrates the clipped chord clip(yc + h) - clip(yc - h), h = sqrt(r^2 - u^2),
    over pieces of u = x - xc split where the circle crosses y = y0 or y = y1;
    on each piece both ends are either clipped (constant) or follow the
    circle (primitive of h).
    """
    lo = np.maximum(x0 - xc, -r)
    hi = np.minimum(x1 - xc, r)
    hi = np.maximum(hi, lo)
    cuts = [lo, hi]
    for y in (y0, y1):
        d = np.abs(y - yc)
        s = np.sqrt(np.maximum(r * r - d * d, 0.0))
        cuts += [np.clip(-s, lo, hi), np.clip(s, lo, hi)]
    u = np.sort(np.stack(np.broadcast_arrays(*cuts), axis=-1), axis=-1)
    p, q = u[..., :-1], u[..., 1:]
    width = q - p
    mid = 0.5 * (p + q)
    rr = r[..., None] if np.ndim(r) else r
    h = np.sqrt(np.maximum(rr * rr - mid * mid, 0.0))
    swept = _primitive(q, rr) - _primitive(p, rr)
    ycc, y0e, y1e = (np.asarray(v)[..., None] for v in (yc, y0, y1))

    def clipped(end, sign):  # integral of clip(yc + sign h, y0, y1) over each piece
        return np.where(end >= y1e, y1e * width, np.where(end <= y0e, y0e * width, ycc * width + sign * swept))

    return np.sum(clipped(ycc + h, 1.0) - clipped(ycc - h, -1.0), axis=-1)


_GAUSS = np.polynomial.legendre.leggauss(12)


def sphere_in_box(c, r, lower, upper):
    """Volume of the sphere (c, r) inside the box [lower, upper] (c, lower, upper (M, 3); r (M,)).

    Integrates the exact cross-section :func:`disk_in_rectangle` along x; the
    integrand is smooth between the x values where the cross-section radius
    equals the distance to a face edge or corner, and each piece gets a
    12-point Gauss-Legendre rule in a variable that flattens both of its ends.
    Spheres are grouped by their number of pieces, so that the faces that do
    not reach a sphere cost nothing.
    """
    xc, yc, zc = c[:, 0], c[:, 1], c[:, 2]
    lo = np.maximum(lower[:, 0] - xc, -r)
    hi = np.maximum(np.minimum(upper[:, 0] - xc, r), lo)
    dy = [lower[:, 1] - yc, upper[:, 1] - yc]
    dz = [lower[:, 2] - zc, upper[:, 2] - zc]
    dists = np.stack([np.abs(v) for v in dy + dz] + [np.hypot(a, b) for a in dy for b in dz], axis=1)  # (M, 8)
    reach = dists < r[:, None]
    s = np.sqrt(np.maximum(r[:, None] ** 2 - dists**2, 0.0))
    # cut points inside [lo, hi]; those of faces out of reach are parked at hi (zero-width pieces at the end)
    cuts = np.where(reach[:, :, None], np.stack([-s, s], axis=2), np.inf).reshape(len(r), -1)
    cuts = np.where(np.isfinite(cuts), np.clip(cuts, lo[:, None], hi[:, None]), hi[:, None])
    u = np.sort(np.concatenate([lo[:, None], cuts, hi[:, None]], axis=1), axis=1)
    pieces = 2 * reach.sum(axis=1) + 1
    g, weights = _smoothed_gauss()  # g' = 0 at the piece ends smooths the (x - x*)^{3/2} onset of a clipped section
    out = np.zeros(len(r))
    for n in np.unique(pieces):
        m = pieces == n
        p, q = u[m, :n], u[m, 1 : n + 1]
        x = p[..., None] + (q - p)[..., None] * g  # (M', pieces, nodes)
        rho = np.sqrt(np.maximum(r[m, None, None] ** 2 - x * x, 0.0))
        e = lambda a, m=m: a[m, None, None]
        area = disk_in_rectangle(e(yc), e(zc), rho, e(lower[:, 1]), e(upper[:, 1]), e(lower[:, 2]), e(upper[:, 2]))
        out[m] = np.sum((q - p) * np.sum(area * weights, axis=-1), axis=-1)
    return out


def clipped_volume(centre, radius, lower, upper) -> np.ndarray:
    """Area (2D) or volume (3D) of each particle inside the box [lower, upper]; broadcasting."""
    centre, lower, upper = (np.asarray(a, dtype=float) for a in (centre, lower, upper))
    radius = np.asarray(radius, dtype=float)
    dim = centre.shape[-1]
    full = np.pi * radius**2 if dim == 2 else 4.0 / 3.0 * np.pi * radius**3
    inside = np.all((centre - radius[..., None] >= lower) & (centre + radius[..., None] <= upper), axis=-1)
    outside = np.any((centre + radius[..., None] <= lower) | (centre - radius[..., None] >= upper), axis=-1)
    out = np.where(inside, full, 0.0)
    cut = ~inside & ~outside
    if not np.any(cut):
        return out
    c, lo, up = (np.broadcast_to(a, out.shape + (dim,))[cut] for a in (centre, lower, upper))
    r = np.broadcast_to(radius, out.shape)[cut]
    if dim == 2:
        out[cut] = disk_in_rectangle(c[:, 0], c[:, 1], r, lo[:, 0], up[:, 0], lo[:, 1], up[:, 1])
        return out
    # depth of each face into the sphere (> 0: the face cuts it off); one face: a spherical cap
    depth = np.concatenate([lo - (c - r[:, None]), (c + r[:, None]) - up], axis=1)
    faces = np.sum(depth > 0, axis=1)
    one = faces == 1
    t = np.max(depth, axis=1)[one]  # cap height cut off
    vol = np.empty(len(r))
    vol[one] = 4.0 / 3.0 * np.pi * r[one] ** 3 - np.pi * t * t * (3 * r[one] - t) / 3.0
    per_axis = (depth[:, :3] > 0).astype(int) + (depth[:, 3:] > 0)
    edge = (faces == 2) & (per_axis.max(axis=1) == 1)
    vol[edge] = _sphere_edge(r[edge], depth[edge])
    many = np.flatnonzero(~one & ~edge)
    for start in range(0, len(many), 4096):  # corners (and cells thinner than a particle): quadrature in batches
        b = many[start : start + 4096]
        vol[b] = sphere_in_box(c[b], r[b], lo[b], up[b])
    out[cut] = vol
    return out


def _smoothed_gauss():
    """Gauss-Legendre nodes g(s) and weights on [0, 1] in the variable x = g(s) = 3 s^2 - 2 s^3 (g' = 0 at both ends)."""
    s, w = _GAUSS
    s = 0.5 * (s + 1.0)
    return 3 * s**2 - 2 * s**3, 0.5 * w * 6 * s * (1 - s)


def _sphere_edge(r, depth):
    """Volume of spheres cut by two faces on different axes (an edge of the box).

    Integrated along the axis of the first face (its limits absorb that face); each
    cross-section is a disk of radius rho(u) cut by one straight line at the signed
    distance delta = r - depth of the second face: kept area
    rho^2 (pi - acos(delta / rho)) + delta sqrt(rho^2 - delta^2). Smooth pieces split
    at rho = |delta|.
    """
    order = np.argsort(~(depth > 0), axis=1, kind="stable")[:, :2]  # the two cutting faces (columns of depth)
    first, second = order[:, 0], order[:, 1]
    d1 = np.take_along_axis(depth, first[:, None], 1)[:, 0]
    d2 = np.take_along_axis(depth, second[:, None], 1)[:, 0]
    lower_face = first < 3
    a = np.where(lower_face, d1 - r, -r)
    b = np.where(lower_face, r, r - d1)
    delta = r - d2
    s = np.sqrt(np.maximum(r * r - delta * delta, 0.0))
    u = np.sort(np.stack([a, np.clip(-s, a, b), np.clip(s, a, b), b], axis=1), axis=1)
    p, q = u[:, :-1], u[:, 1:]
    g, w = _smoothed_gauss()
    x = p[..., None] + (q - p)[..., None] * g
    rho2 = np.maximum(r[:, None, None] ** 2 - x * x, 0.0)
    rho = np.sqrt(rho2)
    dl = delta[:, None, None]
    ratio = np.clip(dl / np.where(rho > 0, rho, 1.0), -1.0, 1.0)
    partial = rho2 * (np.pi - np.arccos(ratio)) + dl * np.sqrt(np.maximum(rho2 - dl * dl, 0.0))
    area = np.where(dl >= rho, np.pi * rho2, np.where(dl <= -rho, 0.0, partial))
    return np.sum((q - p) * np.sum(area * w, axis=-1), axis=-1)


def solid_in_cells(position, radius, lower, upper, shape) -> np.ndarray:
    """Solid area/volume of the particles in each cell of a regular grid.

    Args:
      position: (T, N, d); radius: (N,); lower, upper: (T, d) grid corners; shape: cells per axis.
    Returns:
      (T, *shape) clipped solid area (2D) or volume (3D) per cell.
    """
    t, n, d = position.shape
    shape = tuple(int(s) for s in shape)
    size = (upper - lower) / np.asarray(shape)  # (T, d)
    rel = (position - lower[:, None]) / size[:, None]  # in cell units
    reach = radius[None, :, None] / size[:, None]
    first = np.floor(rel - reach).astype(int)
    span = int(np.ceil(2 * reach.max())) + 1
    solid = np.zeros((t,) + shape)
    frame = np.broadcast_to(np.arange(t)[:, None], (t, n))
    for offset in itertools.product(range(span), repeat=d):
        cell = first + np.asarray(offset)
        ok = np.all((cell >= 0) & (cell < np.asarray(shape)) & (cell <= np.floor(rel + reach)), axis=-1)
        if not ok.any():
            continue
        c = np.where(ok[..., None], cell, 0)
        lo = lower[:, None] + c * size[:, None]
        vol = clipped_volume(position[ok], np.broadcast_to(radius, (t, n))[ok], lo[ok], (lo + size[:, None])[ok])
        np.add.at(solid, (frame[ok],) + tuple(c[ok].T), vol)
    return solid


def porosity(data, region=None, bins=None):
    """Porosity and void ratio of a box and of the cells of a grid in it.

    Args:
      region: ``(lower, upper)`` box corners, (dim,) or (T, dim); default the box bounded by the walls.
      bins: cells per axis (int or one per axis) for the local values; ``None`` for the box only.
    Returns:
      Dataset: ``porosity``, ``void_ratio``, ``solid_fraction`` (time); with ``bins``
      also ``cell_porosity`` and ``cell_void_ratio`` (time, cell_x, cell_y[, cell_z])
      with cell-centre coordinates (``cell_x`` ...) relative to the lower corner.
    """
    f = as_frames(data)
    if region is None:
        lower, upper = f.box()
    else:
        lower, upper = (np.broadcast_to(np.asarray(b, dtype=float), (f.frames, f.dim)) for b in region)
    if np.any(upper <= lower):
        raise ValueError("region: upper must exceed lower on every axis")
    total = np.prod(upper - lower, axis=-1)
    shape = (1,) * f.dim if bins is None else tuple(np.broadcast_to(np.asarray(bins, dtype=int), (f.dim,)))
    if min(shape) < 1:
        raise ValueError(f"bins must be >= 1 per axis; got {bins}")
    solid = solid_in_cells(f.position, f.radius, lower, upper, shape)
    phi = solid.reshape(f.frames, -1).sum(axis=1) / total
    variables = {
        "porosity": (("time",), 1.0 - phi, "1"),
        "void_ratio": (("time",), (1.0 - phi) / phi, "1"),
        "solid_fraction": (("time",), phi, "1"),
    }
    coords = {}
    if bins is not None:
        cells = tuple(f"cell_{a}" for a in f.spatial)
        cell_phi = solid / (total / np.prod(shape)).reshape((-1,) + (1,) * f.dim)
        variables["cell_porosity"] = (("time",) + cells, 1.0 - cell_phi, "1")
        with np.errstate(divide="ignore"):
            variables["cell_void_ratio"] = (("time",) + cells, (1.0 - cell_phi) / cell_phi, "1")
        size = (upper[0] - lower[0]) / np.asarray(shape)
        coords = {name: (np.arange(s) + 0.5) * size[a] for a, (name, s) in enumerate(zip(cells, shape))}
    ds = f.dataset(variables, attrs={"measure": "porosity", "clipping": "exact in 2D, quadrature of exact sections in 3D"})
    return ds.assign_coords(coords)
