"""Specimen quality in one call (O'Sullivan section 7.8): porosity and void ratio,
coordination (with and without rattlers), homogeneity across layers (porosity
and stress by sub-region), and the isotropy of fabric and stress.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from .. import analysis


def quality(sim, system, lower, upper, layers: int = 4, axis: int = -1) -> xr.Dataset:
    """Every quality measure of the specimen ``sim`` (a SimState) in the box ``lower``..``upper``.

    Args:
      sim: the specimen (a :class:`~jaxdem.simulate.SimState`).
      system: its :class:`~jaxdem.simulate.System` (for the contact forces).
      lower: box corner [m].
      upper: opposite box corner [m].
      layers: sub-regions along ``axis`` for the homogeneity measures.
      axis: the layering direction (default the last, vertical).
    Returns:
      Dataset: ``porosity``, ``void_ratio``, ``Z``, ``Z_mechanical``, ``rattler_fraction``,
      ``fabric_anisotropy`` (a of the contact-normal fabric, 0 = isotropic), ``stress_p``,
      ``stress_ratio`` (q/p, 0 = isotropic), and per ``layer``: ``layer_porosity``,
      ``layer_p``, with their spreads ``porosity_spread`` (std over layers) and
      ``stress_spread`` (std of p over layers / mean p).
    """
    if layers < 1:
        raise ValueError(f"layers must be >= 1; got {layers}")
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    f = analysis.frames(sim, system=system)
    whole = analysis.porosity(f, region=(lower, upper))
    coord = analysis.coordination(f)
    fab = analysis.fabric(f)
    sig = analysis.stress(f, region=(lower, upper))
    ax = axis % len(lower)
    edges = np.linspace(lower[ax], upper[ax], layers + 1)
    layer_n, layer_p = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        a, b = lower.copy(), upper.copy()
        a[ax], b[ax] = lo, hi
        layer_n.append(float(analysis.porosity(f, region=(a, b))["porosity"].values.ravel()[0]))
        layer_p.append(float(analysis.stress(f, region=(a, b))["p"].values.ravel()[0]))
    layer_n, layer_p = np.array(layer_n), np.array(layer_p)
    scalar = lambda v: float(np.asarray(v).ravel()[0])  # noqa: E731 - one frame
    p = scalar(sig["p"].values)
    ds = xr.Dataset(
        {
            "porosity": ((), scalar(whole["porosity"].values)),
            "void_ratio": ((), scalar(whole["void_ratio"].values)),
            "Z": ((), scalar(coord["Z"].values)),
            "Z_mechanical": ((), scalar(coord["Z_mechanical"].values)),
            "rattler_fraction": ((), scalar(coord["rattlers"].values) / f.count),
            "fabric_anisotropy": ((), scalar(fab["a"].values)),
            "stress_p": ((), p, {"units": "Pa"}),
            "stress_ratio": ((), scalar(sig["ratio"].values)),
            "layer_porosity": (("layer",), layer_n),
            "layer_p": (("layer",), layer_p, {"units": "Pa"}),
            "porosity_spread": ((), float(layer_n.std())),
            "stress_spread": ((), float(layer_p.std() / abs(layer_p.mean())) if layer_p.mean() else np.nan),
        },
        coords={"layer_bottom": (("layer",), edges[:-1]), "layer_top": (("layer",), edges[1:])},
    )
    return ds
