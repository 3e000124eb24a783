"""Random specimens: a granular gas in a periodic cell or a wall box, ready to be consolidated.

Random sequential addition (host-side NumPy, deterministic in ``seed``):
spheres (disks) with radii uniform in [R (1 - w), R (1 + w)] are placed one
after the other at uniformly random non-overlapping positions in a cube of
the side that gives the requested solid fraction (RSA jams near 0.38 in 3D,
0.55 in 2D; ask for less). The dense or loose state is then made by
consolidation (:func:`jaxdem.lab.scenes.consolidate`): isotropic compression
with a low interparticle friction gives a dense specimen, with a high one a
loose specimen (the usual DEM practice, e.g. Thornton 2000; O'Sullivan §7).
"""

from __future__ import annotations

import numpy as np

from ..specimen.generate import solid_volume as solid_volume  # total particle volume (area in 2D) [m^dim]


def random_gas(n: int, dim: int, radius: float, width: float = 0.2, fraction: float = 0.3, seed: int = 0, periodic: bool = True):
    """Positions, radii and the cube side of ``n`` non-overlapping spheres at solid fraction ``fraction``.

    With ``periodic`` the minimum-image distance is used (a periodic cell of
    that side); otherwise the centres keep R away from the faces (a wall box).
    """
    if not 0 < fraction < (0.35 if dim == 3 else 0.5):
        raise ValueError(f"fraction must be in (0, {0.35 if dim == 3 else 0.5}) for random sequential addition; got {fraction}")
    if not 0 <= width < 1:
        raise ValueError(f"width must be in [0, 1); got {width}")
    rng = np.random.default_rng(seed)
    r = radius * (1.0 + width * (2.0 * rng.random(n) - 1.0))
    side = (solid_volume(r, dim) / fraction) ** (1.0 / dim)
    if not periodic:
        side += 2.0 * r.max()
    x = np.zeros((n, dim))
    for i in range(n):
        for _ in range(100_000):
            p = rng.random(dim) * side if periodic else r[i] + rng.random(dim) * (side - 2 * r[i])
            d = x[:i] - p
            if periodic:
                d -= side * np.round(d / side)
            if i == 0 or np.all(np.einsum("ij,ij->i", d, d) > (r[:i] + r[i]) ** 2):
                break
        else:  # pragma: no cover - guarded by the fraction check
            raise RuntimeError("random_gas: could not place a particle; lower the fraction")
        x[i] = p
    return x, r, side
