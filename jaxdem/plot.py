"""Pictures of states and of their analysis (matplotlib, host-side; O'Sullivan 2011, ch. 8).

Every function draws into ``ax`` if given (and returns it), or makes its own
figure and saves it to ``path`` (and returns the path). Particle plots are
2D, or a slice of a 3D sample: the spheres cut by the plane ``axis = at`` drawn
as their circles of intersection in the two other coordinates.

* :func:`snapshot` side view of a 3D state (the CLI picture);
* :func:`particles` particles coloured by any per-particle field (rotation,
  displacement, stress ...); :func:`rotations` by the accumulated rotation;
* :func:`vectors` displacement or velocity arrows;
* :func:`force_network` contact-force chains, line width proportional to the
  normal force, strong network (f_n > mean) dark, weak network light;
* :func:`rose` rose diagram of contact orientations with the Rothenburg-Bathurst fit;
  :func:`rose_3d` its 3D counterpart (equal-area hemisphere map and meridian section);
* :func:`stress_strain`, :func:`stress_path`, :func:`fabric_evolution` curves;
* :func:`strain_map` Delaunay strain field, :func:`field_map` gridded field
  (e.g. local porosity), :func:`force_distribution`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _start(ax, figsize=(5.5, 5.0), polar=False):
    if ax is not None:
        return ax.figure, ax, False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=figsize, dpi=120, subplot_kw={"projection": "polar"} if polar else None)
    return fig, ax, True


def _finish(fig, ax, own, path):
    if not own:
        return ax
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    _pyplot().close(fig)
    return path


def snapshot(position, radius, color=None, path=None, title: str = "", label: str = "speed [m/s]"):
    """Side view (x-z) of the particles as circles, coloured by ``color``; saved to ``path``."""
    plt = _pyplot()
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    x = np.asarray(position)
    r = np.asarray(radius)
    vertical = x.shape[1] - 1
    order = np.argsort(x[:, 1]) if x.shape[1] == 3 else np.arange(len(x))  # far particles drawn first
    fig, ax = plt.subplots(figsize=(5, 6), dpi=120)
    patches = PatchCollection([Circle((x[i, 0], x[i, vertical]), r[i]) for i in order], cmap="viridis", edgecolor="k", linewidth=0.2)
    if color is not None:
        patches.set_array(np.asarray(color)[order])
        fig.colorbar(patches, ax=ax, label=label, shrink=0.8)
    ax.add_collection(patches)
    ax.set_xlim(x[:, 0].min() - 2 * r.max(), x[:, 0].max() + 2 * r.max())
    ax.set_ylim(min(0.0, x[:, vertical].min() - 2 * r.max()), x[:, vertical].max() + 2 * r.max())
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel(("z" if x.shape[1] == 3 else "y") + " [m]")
    ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    plt.close(fig)
    return path


def section(position, radius, axis: int | None = None, at: float | None = None):
    """In-plane centres (M, 2), radii (M,) and indices of the particles in the picture.

    2D: all particles. 3D: the spheres cut by the plane ``position[axis] = at``
    (default axis 1 at mid-height of the sample: the x-z plane), drawn as their
    circles of intersection.
    """
    x = np.asarray(position, dtype=float)
    r = np.asarray(radius, dtype=float)
    if x.shape[1] == 2:
        return x, r, np.arange(len(x)), (0, 1)
    axis = 1 if axis is None else int(axis)
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2 for a 3D slice; got {axis}")
    at = 0.5 * (x[:, axis].min() + x[:, axis].max()) if at is None else float(at)
    d = x[:, axis] - at
    cut = np.abs(d) < r
    keep = [a for a in range(3) if a != axis]
    return x[cut][:, keep], np.sqrt(r[cut] ** 2 - d[cut] ** 2), np.flatnonzero(cut), tuple(keep)


def _axes_labels(ax, keep, title):
    names = "xyz"
    ax.set_xlabel(f"{names[keep[0]]} [m]")
    ax.set_ylabel(f"{names[keep[1]]} [m]")
    ax.set_aspect("equal")
    ax.set_title(title)


def _circles(ax, centre, radius, color=None, cmap="viridis", norm=None, **style):
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    patches = PatchCollection([Circle(c, s) for c, s in zip(centre, radius)], cmap=cmap, norm=norm, **style)
    if color is not None:
        patches.set_array(np.asarray(color))
    ax.add_collection(patches)
    pad = 1.5 * float(np.max(radius)) if len(radius) else 0.0
    ax.set_xlim(centre[:, 0].min() - pad, centre[:, 0].max() + pad)
    ax.set_ylim(centre[:, 1].min() - pad, centre[:, 1].max() + pad)
    return patches


def particles(position, radius, color=None, path=None, ax=None, cmap="viridis", label: str = "", title: str = "",
              symmetric: bool = False, axis: int | None = None, at: float | None = None):
    """Particles coloured by a per-particle field (2D, or a slice of 3D).

    Args:
      color: (N,) values (rotation, displacement, stress ...), or ``None`` for plain grey.
      symmetric: colour scale symmetric about zero (signed fields such as rotation).
      axis: normal axis of the slicing plane in 3D (see :func:`section`).
      at: position of the slicing plane along ``axis`` [m].
    """
    from matplotlib.colors import Normalize

    c, r, idx, keep = section(position, radius, axis, at)
    fig, ax, own = _start(ax)
    values = None if color is None else np.asarray(color)[idx]
    norm = None
    if values is not None and symmetric:
        top = float(np.max(np.abs(values))) or 1.0
        norm = Normalize(-top, top)
    patches = _circles(ax, c, r, values, cmap=cmap, norm=norm, edgecolor="k", linewidth=0.15,
                       facecolor="0.8" if values is None else None)
    if values is not None:
        fig.colorbar(patches, ax=ax, label=label, shrink=0.8)
    _axes_labels(ax, keep, title)
    return _finish(fig, ax, own, path)


def rotations(position, radius, orientation, path=None, ax=None, title: str = "", axis: int | None = None, at: float | None = None,
              degrees: bool = True):
    """Particles coloured by their accumulated rotation (O'Sullivan 2011 ch. 8: rotations in a shear band).

    Args:
      orientation: (N, 1) angles theta [rad] (2D; drawn signed, counter-clockwise
        positive, on a symmetric scale) or (N, 4) quaternions (3D; drawn as the
        angle of the net rotation, :func:`jaxdem.state.rotation_angle`), as
        recorded with ``record=("orientation", ...)`` from a
        ``State.create(..., orientation=True)``.
      degrees: label and colour in degrees (else radians).
    """
    from .state import rotation_angle

    orientation = np.asarray(orientation)
    angle = np.asarray(rotation_angle(orientation))
    if degrees:
        angle = np.degrees(angle)
    unit = "deg" if degrees else "rad"
    signed = orientation.shape[-1] == 1
    label = f"rotation [{unit}]" if signed else f"rotation angle [{unit}]"
    return particles(position, radius, color=angle, path=path, ax=ax, cmap="coolwarm" if signed else "viridis", label=label, title=title,
                     symmetric=signed, axis=axis, at=at)


def vectors(position, vector, radius, path=None, ax=None, title: str = "", label: str = "", scale_units: float = 1.0,
            axis: int | None = None, at: float | None = None):
    """Arrows (displacement, velocity ...) at the particle centres over their outlines, coloured by length.

    The longest arrow is drawn 2.5 largest radii long; ``scale_units`` multiplies the
    lengths shown in the colour bar (1e3 for mm). In 3D the in-plane components on a slice.
    """
    c, s, idx, keep = section(position, radius, axis, at)
    fig, ax, own = _start(ax)
    _circles(ax, c, s, facecolor="none", edgecolor="0.75", linewidth=0.3)
    vv = np.asarray(vector, dtype=float)[idx][:, list(keep)]
    size = np.linalg.norm(vv, axis=1)
    longest = float(size.max(initial=0.0))
    scale = longest / (2.5 * float(np.max(s))) if longest > 0 else 1.0
    q = ax.quiver(c[:, 0], c[:, 1], vv[:, 0], vv[:, 1], size * scale_units, cmap="plasma", angles="xy", scale_units="xy",
                  scale=scale, width=0.003)
    fig.colorbar(q, ax=ax, label=label, shrink=0.8)
    _axes_labels(ax, keep, title)
    return _finish(fig, ax, own, path)


def force_network(frames, t: int = -1, path=None, ax=None, title: str = "", max_width: float = 4.0, walls: bool = True):
    """Contact-force network of frame ``t``: a segment between the centres of each contact, width
    proportional to its normal force; strong network (f_n > mean f_n) dark red, weak network grey.

    2D only (in 3D, slice the sample first). ``frames`` is anything
    :func:`jaxdem.analysis.frames` reads. Returns the path, or ``ax`` if given.
    """
    from matplotlib.collections import LineCollection

    from .analysis import frames as as_frames

    f = as_frames(frames)
    if f.dim != 2:
        raise ValueError("force_network draws 2D samples; slice a 3D sample first")
    t = range(f.frames)[t]
    mask = f.unique[t]
    fn = f.normal_force[t][mask]
    x = f.position[t]
    i = np.broadcast_to(np.arange(f.count)[:, None], mask.shape)[mask]
    j = f.contact_index[t][mask]
    segments = np.stack([x[i], x[j]], axis=1)
    width = max_width * np.clip(fn, 0, None) / max(float(fn.max(initial=0.0)), 1e-300)
    strong = fn > fn.mean() if len(fn) else np.zeros(0, bool)
    fig, ax, own = _start(ax)
    _circles(ax, x, f.radius, facecolor="none", edgecolor="0.85", linewidth=0.3)
    for sel, colour in ((~strong, "0.55"), (strong, "darkred")):
        ax.add_collection(LineCollection(segments[sel], linewidths=width[sel], colors=colour, capstyle="round"))
    if walls and f.has_walls and f.wall_contact_force is not None:
        wc = f.wall_in_contact[t]
        pi, _ = np.nonzero(wc)
        ends = x[pi] + f.wall_lever[t][wc]
        fw = np.linalg.norm(f.wall_contact_force[t][wc], axis=-1)
        ax.add_collection(LineCollection(np.stack([x[pi], ends], axis=1), linewidths=max_width * fw / max(float(fn.max(initial=0.0)), 1e-300),
                                         colors="navy"))
    _axes_labels(ax, (0, 1), title)
    return _finish(fig, ax, own, path)


def rose(rose_ds, path=None, ax=None, labels=None, title: str = "contact orientations"):
    """Rose diagram(s) from :func:`jaxdem.analysis.rose`: bars of the density, the fitted
    E(theta) = (1/2 pi)[1 + a cos 2(theta - theta_a)] as a line; one colour per frame.
    A 3D rose (:func:`jaxdem.analysis.rose_3d`) is drawn by :func:`rose_3d`."""
    if "polar" in rose_ds.dims:
        return rose_3d(rose_ds, path=path, labels=labels, title=title)
    fig, ax, own = _start(ax, figsize=(5.5, 5.5), polar=True)
    ds = rose_ds if "time" in rose_ds.dims else rose_ds.expand_dims("time")
    theta = ds["angle"].values
    width = theta[1] - theta[0]
    closed = np.append(theta, theta[0] + 2 * np.pi)
    for k in range(ds.sizes["time"]):
        one = ds.isel(time=k)
        colour = f"C{k}"
        name = labels[k] if labels is not None else f"t = {float(one['time']):.3g} s"
        ax.bar(theta, one["density"].values, width=width, alpha=0.35, color=colour, edgecolor=colour, linewidth=0.5)
        ax.plot(closed, np.append(one["fit"].values, one["fit"].values[0]), color=colour, linewidth=1.5,
                label=f"{name}: a = {float(one['a']):.3f}, theta_a = {np.degrees(float(one['theta_a'])):.0f} deg")
    ax.set_title(title)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.28), fontsize=8)
    return _finish(fig, ax, own, path)


def rose_3d(rose_ds, path=None, labels=None, title: str = "contact orientations (3D)", frame: int = -1):
    """The 3D rose from :func:`jaxdem.analysis.rose_3d`, in two panels.

    Left: E(n) of one frame (``frame``) on the upper hemisphere in Lambert's
    azimuthal equal-area projection about +z (radius sqrt(2) sin(theta/2), so
    equal areas on the sphere stay equal on the page; the rim is the x-y
    plane), with the fitted (1/4 pi)[1 + a_ij n_i n_j] as contours. Right: the
    meridian section -- E averaged over the azimuth against the polar angle
    from z, mirrored into a full rose -- with its fit, one colour per frame.
    """
    plt = _pyplot()
    fig = plt.figure(figsize=(10.5, 5.2), dpi=120)
    left = fig.add_subplot(1, 2, 1, projection="polar")
    right = fig.add_subplot(1, 2, 2, projection="polar")
    ds = rose_ds if "time" in rose_ds.dims else rose_ds.expand_dims("time")
    one = ds.isel(time=frame)
    polar, azimuth = ds["polar"].values, ds["azimuth"].values
    n_p, n_a = len(polar), len(azimuth)
    r_edges = np.sqrt(2.0) * np.sin(0.5 * np.arccos(1.0 - np.arange(n_p + 1) / n_p))  # equal-area band edges
    a_edges = np.linspace(0.0, 2 * np.pi, n_a + 1)
    mesh = left.pcolormesh(a_edges, r_edges, one["density"].values * 4 * np.pi, cmap="viridis", shading="flat")
    r_c = np.sqrt(2.0) * np.sin(0.5 * polar)
    contours = left.contour(azimuth, r_c, one["fit"].values * 4 * np.pi, colors="w", linewidths=0.8)
    left.clabel(contours, fontsize=6, fmt="%.2f")
    left.set_yticklabels([])
    left.set_title(f"4 pi E(n), upper hemisphere (equal-area, +z at centre); a = {float(one['a']):.3f}", fontsize=9)
    fig.colorbar(mesh, ax=left, shrink=0.7, label="4 pi E(n)  (1 = isotropic)")
    angle = np.concatenate([polar, np.pi - polar[::-1], np.pi + polar, 2 * np.pi - polar[::-1]])
    fine = np.linspace(0.0, 2 * np.pi, 361)
    for k in range(ds.sizes["time"]):
        f_k = ds.isel(time=k)
        name = labels[k] if labels is not None else f"t = {float(f_k['time']):.3g} s"
        m = 4 * np.pi * f_k["meridian_density"].values
        a = f_k["anisotropy"].values
        # azimuthal mean of 1 + a_ij n_i n_j: 1 + a_zz cos^2 + (a_xx + a_yy)/2 sin^2 (cross terms average out)
        fit = 1 + a[2, 2] * np.cos(fine) ** 2 + 0.5 * (a[0, 0] + a[1, 1]) * np.sin(fine) ** 2
        right.plot(angle, np.concatenate([m, m[::-1], m, m[::-1]]), "o", markersize=3, color=f"C{k}")
        right.plot(fine, fit, color=f"C{k}", linewidth=1.5, label=f"{name}: a = {float(f_k['a']):.3f}")
    right.set_theta_zero_location("N")
    right.set_title("meridian section: 4 pi E against the angle from z (points), fit (lines)", fontsize=9)
    right.legend(loc="lower center", bbox_to_anchor=(0.5, -0.28), fontsize=8)
    fig.suptitle(title)
    return _finish(fig, right, True, path)


def stress_strain(strain, curves: dict, volumetric=None, path=None, ax=None, xlabel: str = "axial strain [-]",
                  ylabel: str = "stress ratio q/p [-]", title: str = "stress-strain"):
    """Curves (name -> values over the frames) against ``strain``; optional volumetric strain on a second axis."""
    fig, ax, own = _start(ax, figsize=(6.0, 4.8))
    e = np.asarray(strain)
    handles, names = _curves(ax, e, curves, xlabel, ylabel, title)
    if volumetric is not None:
        twin = ax.twinx()
        (line,) = twin.plot(e, np.asarray(volumetric), color="k", linestyle="--", label="volumetric strain (best fit)")
        twin.set_ylabel("volumetric strain [-] (compression +)")
        handles, names = handles + [line], names + [line.get_label()]
    _legend_below(ax, handles, names)
    return _finish(fig, ax, own, path)


def stress_path(p, q, path=None, ax=None, label: str = "", extra: dict | None = None, units: str | None = None,
                title: str = "stress path"):
    """q against p (and further named (p, q) paths in ``extra``), with the start marked."""
    fig, ax, own = _start(ax, figsize=(5.5, 4.5))
    unit = units or getattr(p, "attrs", {}).get("units", "")
    for k, (name, (pp, qq)) in enumerate({label: (p, q), **(extra or {})}.items()):
        pp, qq = np.asarray(pp), np.asarray(qq)
        ax.plot(pp, qq, color=f"C{k}", label=name or None)
        ax.plot(pp[:1], qq[:1], "o", color=f"C{k}")
    ax.set_xlabel(f"p [{unit}]")
    ax.set_ylabel(f"q [{unit}]")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.set_title(title)
    return _finish(fig, ax, own, path)


def _curves(ax, x, curves: dict, xlabel: str, ylabel: str, title: str):
    """Named curves against ``x`` on ``ax``; returns the legend handles and names."""
    for k, (name, values) in enumerate(curves.items()):
        ax.plot(x, np.asarray(values), label=name, color=f"C{k}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    return ax.get_legend_handles_labels()


def _legend_below(ax, handles, names):
    ax.legend(handles, names, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)


def fabric_evolution(strain, anisotropies: dict, coordination: dict | None = None, path=None, ax=None,
                     xlabel: str = "axial strain [-]", title: str = "fabric evolution"):
    """Fabric anisotropies (name -> values) against strain; coordination numbers on a second axis."""
    fig, ax, own = _start(ax, figsize=(6.0, 4.8))
    e = np.asarray(strain)
    handles, names = _curves(ax, e, anisotropies, xlabel, "anisotropy [-]", title)
    if coordination:
        twin = ax.twinx()
        for k, (name, values) in enumerate(coordination.items()):
            (line,) = twin.plot(e, np.asarray(values), color="k", linestyle=["--", ":", "-."][k % 3], label=name)
            handles, names = handles + [line], names + [name]
        twin.set_ylabel("coordination number [-]")
    _legend_below(ax, handles, names)
    return _finish(fig, ax, own, path)


def strain_map(position, vertices, values, path=None, ax=None, label: str = "", title: str = "", cmap="magma",
               symmetric: bool = False):
    """Per-triangle field (e.g. :func:`jaxdem.analysis.delaunay_strain` ``deviatoric``) on the triangles
    ``vertices`` (S, 3) of the 2D ``position`` (N, 2)."""
    from matplotlib.colors import Normalize

    x = np.asarray(position, dtype=float)
    if x.shape[1] != 2:
        raise ValueError("strain_map draws 2D triangulations")
    v = np.asarray(values, dtype=float)
    fig, ax, own = _start(ax)
    norm = None
    if symmetric:
        top = float(np.nanmax(np.abs(v))) or 1.0
        norm = Normalize(-top, top)
    else:
        norm = Normalize(*np.nanpercentile(v, [2, 95]))  # a few distorted boundary triangles would set the scale
    tri = ax.tripcolor(x[:, 0], x[:, 1], np.asarray(vertices), facecolors=v, cmap=cmap, norm=norm)
    fig.colorbar(tri, ax=ax, label=label, shrink=0.8)
    _axes_labels(ax, (0, 1), title)
    return _finish(fig, ax, own, path)


def field_map(field, path=None, ax=None, label: str = "", title: str = "", cmap="viridis"):
    """A gridded 2D field (an xarray DataArray with two cell dimensions, e.g. ``cell_porosity``)."""
    dims = [d for d in field.dims if d != "time"]
    if len(dims) != 2:
        raise ValueError(f"field_map needs a field on two cell dimensions; got {field.dims}")
    fig, ax, own = _start(ax)
    x, y = field[dims[0]].values, field[dims[1]].values
    mesh = ax.pcolormesh(x, y, field.transpose(dims[1], dims[0]).values, cmap=cmap, shading="nearest")
    fig.colorbar(mesh, ax=ax, label=label, shrink=0.8)
    ax.set_xlabel(f"{dims[0]} [m]")
    ax.set_ylabel(f"{dims[1]} [m]")
    ax.set_aspect("equal")
    ax.set_title(title)
    return _finish(fig, ax, own, path)


def force_distribution(dist_ds, path=None, ax=None, labels=None, title: str = "normal contact force distribution"):
    """Probability density of f_n / <f_n> (from :func:`jaxdem.analysis.force_distribution`), log scale."""
    fig, ax, own = _start(ax, figsize=(5.5, 4.2))
    ds = dist_ds if "time" in dist_ds.dims else dist_ds.expand_dims("time")
    for k in range(ds.sizes["time"]):
        one = ds.isel(time=k)
        name = labels[k] if labels is not None else f"t = {float(one['time']):.3g} s"
        d = one["density"].values
        ax.semilogy(one["force_ratio"].values[d > 0], d[d > 0], "o-", markersize=3, label=name, color=f"C{k}")
    ax.axvline(1.0, color="0.5", linewidth=0.8)
    ax.set_xlabel("f_n / <f_n> [-]")
    ax.set_ylabel("probability density [-]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _finish(fig, ax, own, path)
