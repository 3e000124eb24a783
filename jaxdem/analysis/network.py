"""The contact-force network: force distributions, strong and weak networks,
and graph measures of the contact network (O'Sullivan 2011, §10.3, §10.7).

* Strong / weak network (Radjai et al. 1998; §10.3): in each frame a contact
  is *strong* if its normal force exceeds the mean normal force of all
  contacts in that frame, *weak* otherwise. The strong network carries
  almost all of the deviatoric stress; the weak one acts like a fluid.
* Force distribution: probability density of f_n / <f_n> per frame.
* Graph (§10.7): the particles as nodes and contacts as edges
  (``scipy.sparse.csgraph``); connected clusters, the largest one, and the
  number of independent cycles (cyclomatic number E - V + C). In 2D the
  contact graph is planar and its independent cycles are its bounded faces,
  i.e. the cells of the void graph.
"""

from __future__ import annotations

import numpy as np

from .frames import frames as as_frames

NETWORKS = ("all", "strong", "weak")


def network_mask(f, network: str = "all") -> np.ndarray:
    """(T, N, K) bool: each contact once (i < j), restricted to the strong or weak network."""
    if network not in NETWORKS:
        raise ValueError(f"network must be one of {NETWORKS}; got {network!r}")
    unique = f.unique
    if network == "all":
        return unique
    fn = f.normal_force
    count = np.maximum(unique.sum(axis=(1, 2)), 1)
    mean = np.where(unique, fn, 0.0).sum(axis=(1, 2)) / count
    strong = fn > mean[:, None, None]
    return unique & (strong if network == "strong" else ~strong)


def force_distribution(data, bins: int = 40, max_ratio: float = 6.0):
    """Probability density of the normalised normal force f_n / <f_n> in each frame.

    Returns:
      Dataset: ``density`` (time, force_ratio) [1], ``mean_force`` (time) [N],
      ``max_force`` (time) [N], ``contacts`` (time); bin centres as the
      ``force_ratio`` coordinate (contacts above ``max_ratio`` fall outside the histogram).
    """
    f = as_frames(data)
    mask = f.unique
    fn = f.normal_force
    count = mask.sum(axis=(1, 2))
    mean = np.where(mask, fn, 0.0).sum(axis=(1, 2)) / np.maximum(count, 1)
    ratio = fn / np.where(mean > 0, mean, 1.0)[:, None, None]
    edges = np.linspace(0.0, max_ratio, bins + 1)
    which = np.clip(np.digitize(ratio, edges) - 1, 0, bins)  # bin index; `bins` = beyond max_ratio
    which = np.where(mask & (ratio >= 0) & (ratio < max_ratio), which, bins)
    hist = np.zeros((f.frames, bins + 1))
    np.add.at(hist, (np.broadcast_to(np.arange(f.frames)[:, None, None], which.shape), which), 1.0)
    density = hist[:, :bins] / (np.maximum(count, 1)[:, None] * np.diff(edges)[None])
    centres = 0.5 * (edges[1:] + edges[:-1])
    ds = f.dataset({
        "density": (("time", "force_ratio"), density, "1"),
        "mean_force": (("time",), mean, "N"),
        "max_force": (("time",), np.where(mask, fn, -np.inf).max(axis=(1, 2), initial=0.0), "N"),
        "contacts": (("time",), count, None),
    }, attrs={"measure": "normal contact force distribution"})
    return ds.assign_coords(force_ratio=centres)


def strong_weak(data, volume=None):
    """Contacts and stress carried by the strong and the weak network (§10.3).

    Stress of each sub-network: -(1/V) sum f (x) l over its contacts (particle
    contacts only, compression positive; :func:`jaxdem.analysis.stress.love_weber`).

    Returns:
      Dataset with dim ``network`` = strong, weak: ``contacts``, ``fraction``
      of contacts, ``stress`` (time, network, i, j), ``p``, ``q``.
    """
    from .stress import _region_volume, invariants, love_weber

    f = as_frames(data)
    vol, _ = _region_volume(f, None, volume)
    rows = []
    for network in ("strong", "weak"):
        mask = network_mask(f, network)
        t = f.frames
        sigma = love_weber(f.contact_force.reshape(t, -1, f.dim), f.branch.reshape(t, -1, f.dim), mask.reshape(t, -1), vol)
        rows.append((mask.sum(axis=(1, 2)), sigma))
    counts = np.stack([r[0] for r in rows], axis=1)
    sigma = np.stack([r[1] for r in rows], axis=1)
    inv = invariants(sigma)
    ds = f.dataset({
        "contacts": (("time", "network"), counts, None),
        "fraction": (("time", "network"), counts / np.maximum(counts.sum(axis=1, keepdims=True), 1), "1"),
        "stress": (("time", "network", "i", "j"), sigma, f.stress_units),
        "p": (("time", "network"), inv["p"], f.stress_units),
        "q": (("time", "network"), inv["q"], f.stress_units),
    }, attrs={"measure": "strong/weak network (strong: f_n > mean f_n)", "convention": "compression positive"})
    return ds.assign_coords(network=["strong", "weak"])


def contact_graph(data, exclude=None):
    """Graph measures of the contact network in each frame (§10.7).

    Args:
      exclude: (T, N) or (N,) bool, particles left out (e.g. the rattlers of
        :func:`jaxdem.analysis.packing.coordination`).
    Returns:
      Dataset (time): ``clusters`` (connected components with at least one
      contact), ``largest_cluster`` (particles), ``cycles`` (independent cycles
      E - V + C; in 2D the void cells bounded by contacts), ``edges``.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = as_frames(data)
    mask = f.unique
    if exclude is not None:
        keep = ~np.broadcast_to(np.asarray(exclude, bool), (f.frames, f.count))
        mask = mask & keep[:, :, None] & f.gather(keep)
    out = np.zeros((f.frames, 4), dtype=np.int64)
    rows = np.broadcast_to(np.arange(f.count)[:, None], mask.shape[1:])
    for t in range(f.frames):  # one sparse graph per frame (csgraph has no batch axis)
        m = mask[t]
        i, j = rows[m], f.contact_index[t][m]
        graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(f.count, f.count))
        _, label = connected_components(graph, directed=False)
        touched = np.zeros(f.count, bool)
        touched[i], touched[j] = True, True
        sizes = np.bincount(label[touched], minlength=f.count)
        clusters = int(np.count_nonzero(sizes))
        out[t] = clusters, int(sizes.max(initial=0)), len(i) - int(touched.sum()) + clusters, len(i)
    return f.dataset({
        "clusters": (("time",), out[:, 0], None),
        "largest_cluster": (("time",), out[:, 1], None),
        "cycles": (("time",), out[:, 2], None),
        "edges": (("time",), out[:, 3], None),
    }, attrs={"measure": "contact graph"})

