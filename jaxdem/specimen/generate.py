"""Random generation without overlap (O'Sullivan section 7.2): random sequential
addition (RSA) of given radii into a box, a cylinder or a periodic cell.

Particles are placed largest first; each gets up to ``attempts`` uniformly drawn
trial centres inside the region (shrunk by its radius for rigid boundaries) and
takes the first one that overlaps no placed particle by more than
``tolerance`` (a fraction of the smaller radius; default 0: no overlap). The
overlap check uses a uniform cell grid of side 2 r_max, so one trial costs a
constant number of distance evaluations; trials are drawn and tested in
vectorised batches. RSA jams near a solid fraction of ~0.38 (3D spheres) or
~0.55 (2D disks); denser specimens come from radius expansion or compaction
(``jaxdem.specimen.compact``), as the book recommends.

Reproducible from a ``jax.random`` key; host-side (NumPy), not jit.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np


class GenerationError(RuntimeError):
    """RSA could not place every particle: the region is too full for random addition."""


@dataclasses.dataclass(frozen=True)
class Box:
    """Axis-aligned box ``lower``..``upper`` [m]; ``periodic=True`` for a periodic cell
    (particles may cross the faces; overlaps use the minimum image)."""

    lower: tuple
    upper: tuple
    periodic: bool = False

    def __post_init__(self):
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != hi.shape or lo.ndim != 1 or lo.size not in (2, 3) or not np.all(hi > lo):
            raise ValueError(f"Box: lower and upper need 2 or 3 components with upper > lower; got {self.lower}, {self.upper}")

    @property
    def dim(self) -> int:
        return len(self.lower)

    @property
    def volume(self) -> float:
        return float(np.prod(np.subtract(self.upper, self.lower)))

    def trial(self, rng: np.random.Generator, radius: float, n: int) -> np.ndarray:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if not self.periodic:
            lo, hi = lo + radius, hi - radius
            if np.any(hi <= lo):
                raise GenerationError(f"a particle of radius {radius:g} m does not fit in the box")
        return rng.uniform(lo, hi, size=(n, self.dim))


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder (axis along the last coordinate) of ``radius`` [m], base centre
    ``base`` and ``height`` [m]; in 2D a rectangle of width 2 ``radius``."""

    radius: float
    height: float
    base: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if not (self.radius > 0 and self.height > 0):
            raise ValueError(f"Cylinder: radius and height must be > 0; got {self.radius}, {self.height}")

    @property
    def dim(self) -> int:
        return len(self.base)

    @property
    def periodic(self) -> bool:
        return False

    @property
    def volume(self) -> float:
        return float(np.pi * self.radius**2 * self.height) if self.dim == 3 else float(2 * self.radius * self.height)

    def trial(self, rng: np.random.Generator, radius: float, n: int) -> np.ndarray:
        room = self.radius - radius
        if room <= 0 or self.height <= 2 * radius:
            raise GenerationError(f"a particle of radius {radius:g} m does not fit in the cylinder")
        z = rng.uniform(radius, self.height - radius, size=n)
        if self.dim == 2:
            return np.asarray(self.base) + np.column_stack([rng.uniform(-room, room, n), z])
        rho = room * np.sqrt(rng.uniform(0, 1, n))  # uniform over the disk
        phi = rng.uniform(0, 2 * np.pi, n)
        return np.asarray(self.base) + np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


class _Grid:
    """Dense cell hash of placed particles (cell side >= 2 r_max): every trial in a batch is
    tested against the particles of its 3^dim neighbouring cells in one vectorised step."""

    def __init__(self, lower, upper, cell: float, periodic: bool):
        self.lower = np.asarray(lower, float)
        self.extent = np.asarray(upper, float) - self.lower
        self.shape = np.maximum(1, np.floor(self.extent / cell).astype(int))
        if np.prod(self.shape) > 4_000_000:
            raise ValueError("region too large relative to the particles for the generation grid (> 4e6 cells)")
        self.cell = self.extent / self.shape
        self.periodic = periodic
        self.slots = np.full((int(np.prod(self.shape)), 8), -1, np.int64)
        self.fill = np.zeros(int(np.prod(self.shape)), np.int64)
        dim = len(self.shape)
        self.offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * dim, indexing="ij"), -1).reshape(-1, dim)

    def _flat(self, k: np.ndarray) -> np.ndarray:
        """Flat cell ids; cells outside a non-periodic grid map to -1."""
        if self.periodic:
            k = np.mod(k, self.shape)
            inside = np.ones(k.shape[:-1], bool)
        else:
            inside = np.all((k >= 0) & (k < self.shape), axis=-1)
            k = np.clip(k, 0, self.shape - 1)
        return np.where(inside, np.ravel_multi_index(tuple(np.moveaxis(k, -1, 0)), self.shape), -1)

    def _key(self, x) -> np.ndarray:
        return np.floor((x - self.lower) / self.cell).astype(int)

    def add(self, i: int, x) -> None:
        c = int(self._flat(self._key(x)[None])[0]) if self.periodic else int(self._flat(np.clip(self._key(x), 0, self.shape - 1)[None])[0])
        if self.fill[c] == self.slots.shape[1]:
            self.slots = np.concatenate([self.slots, np.full_like(self.slots, -1)], axis=1)
        self.slots[c, self.fill[c]] = i
        self.fill[c] += 1

    def candidates(self, trial: np.ndarray) -> np.ndarray:
        """(B, 3^dim * capacity) indices of placed particles near each trial centre (-1: none)."""
        cells = self._flat(self._key(trial)[:, None, :] + self.offsets[None])  # (B, 3^dim)
        if self.periodic and np.any(self.shape < 3):  # small grids: the same cell may appear twice among the offsets
            cells = np.where(np.arange(cells.shape[1]) > np.argmax(cells[:, :, None] == cells[:, None, :], axis=2), -1, cells)
        near = np.where(cells[..., None] >= 0, self.slots[np.maximum(cells, 0)], -1)
        return near.reshape(len(trial), -1)


def random_packing(key, radii, region: Box | Cylinder, attempts: int = 2000, tolerance: float = 0.0) -> np.ndarray:
    """Centres for ``radii`` in ``region`` (:class:`Box` or :class:`Cylinder`) with no overlap.

    Args:
      key: ``jax.random`` key (the whole packing is a function of it).
      radii: (N,) radii [m]; returned positions follow this order.
      region: a :class:`Box` (optionally periodic) or a :class:`Cylinder`.
      attempts: trial centres per particle before giving up.
      tolerance: allowed overlap as a fraction of the smaller radius (0: none).
    Returns:
      (N, dim) positions.
    Raises:
      GenerationError: naming how many particles were placed and the solid fraction reached.
    """
    radii = np.asarray(radii, float)
    if radii.ndim != 1 or radii.size == 0 or not np.all(np.isfinite(radii) & (radii > 0)):
        raise ValueError("radii must be a non-empty 1-D array of finite values > 0 m")
    if attempts < 1:
        raise ValueError(f"attempts must be >= 1; got {attempts}")
    if not 0 <= tolerance < 1:
        raise ValueError(f"tolerance must be in [0, 1); got {tolerance}")
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().astype(np.uint32))
    dim = region.dim
    if isinstance(region, Box):
        lower, upper = np.asarray(region.lower, float), np.asarray(region.upper, float)
    else:
        base = np.asarray(region.base, float)
        lower = base - np.r_[[region.radius] * (dim - 1), 0.0]
        upper = base + np.r_[[region.radius] * (dim - 1), region.height]
    grid = _Grid(lower, upper, 2 * radii.max(), region.periodic)
    extent = upper - lower
    order = np.argsort(-radii, kind="stable")
    pos = np.zeros((len(radii), dim))
    placed = np.zeros(len(radii), bool)
    for count, i in enumerate(order):
        r = radii[i]
        batch = 4
        tried = 0
        while tried < attempts and not placed[i]:
            trial = region.trial(rng, r, min(batch, attempts - tried))
            tried += len(trial)
            batch = min(4 * batch, 256)  # few trials while the region is empty, more as it fills
            near = grid.candidates(trial)
            d = pos[np.maximum(near, 0)] - trial[:, None, :]
            if region.periodic:
                d -= extent * np.round(d / extent)
            gap = np.linalg.norm(d, axis=-1) - (radii[np.maximum(near, 0)] + r)
            ok = np.all((near < 0) | (gap >= -tolerance * np.minimum(radii[np.maximum(near, 0)], r)), axis=1)
            if ok.any():
                x = trial[np.argmax(ok)]
                if region.periodic:
                    x = lower + np.mod(x - lower, extent)
                pos[i], placed[i] = x, True
                grid.add(i, x)
        if not placed[i]:
            solid = solid_volume(radii[placed], dim) / region.volume
            raise GenerationError(f"random_packing placed {count} of {len(radii)} particles (solid fraction {solid:.3f}) and "
                                  f"found no room for radius {r:g} m in {attempts} attempts; use a larger region, fewer "
                                  "particles, or generate loose and compact (radius expansion)")
    return pos


def spatial_order(position, width: float | None = None, radii=None) -> np.ndarray:
    """The permutation that puts particles in Z-order (Morton order) of a grid of cells of side ``width``.

    Contact forces gather the state of both particles of every listed pair and
    add the forces back into both; with the particles stored in a random order
    (as random sequential addition leaves them: placed largest first, stored in
    the order of their radii) those reads and writes jump across the whole
    state arrays, with neighbours in space neighbours in memory they stay in
    cache. The cell coordinates c_d = floor((x_d - min x_d) / width) are
    bit-interleaved into one key (21 bits per axis in 3D, 31 in 2D) and sorted
    (stable); ``width`` defaults to the largest diameter, 2 max(radii), or the
    mean spacing of the centres if no radii are given.

    Measured (docs/performance.md, fifteenth session; ``experiments/memory_order.py``:
    the settle scene, float64, 2 cores, 200-step scans alternated in one process):
    31,250 spheres at step 12,000 in a random order 10.98 ms per step, in this
    order 10.04 (the benchmark's lattice order, already coherent, 9.82); 8,192
    spheres at step 6,000 2.65 against 2.38 (lattice order 2.43); 2,000 spheres,
    whose state stays in cache, 0.551 against 0.547: no difference.

    Returns:
      (N,) int permutation ``p``: ``position[p]`` (and every per-particle array
      indexed by ``p``) is the same specimen stored in Z-order.
    """
    x = np.asarray(position, float)
    if x.ndim != 2 or x.shape[1] not in (2, 3) or not np.all(np.isfinite(x)):
        raise ValueError(f"position must be a finite (N, 2) or (N, 3) array; got shape {x.shape}")
    if width is None:
        if radii is not None:
            width = 2.0 * float(np.max(radii))
        else:
            extent = np.ptp(x, axis=0) if len(x) > 1 else np.ones(x.shape[1])
            width = float(np.prod(np.maximum(extent, 1e-300)) / len(x)) ** (1.0 / x.shape[1])
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"width must be a finite cell side > 0 m; got {width}")
    dim = x.shape[1]
    bits = 63 // dim
    cell = np.floor((x - x.min(axis=0)) / width)
    if np.any(cell >= 2.0**bits):
        raise ValueError(f"width = {width:g} m: the specimen spans more than 2^{bits} cells along an axis; use a larger width")
    cell = cell.astype(np.uint64)
    key = np.zeros(len(x), np.uint64)
    for b in range(bits):
        for d in range(dim):
            key |= ((cell[:, d] >> np.uint64(b)) & np.uint64(1)) << np.uint64(dim * b + d)
    return np.argsort(key, kind="stable")


def solid_volume(radii, dim: int) -> float:
    """Total volume of spheres (``dim`` = 3) or area of disks (``dim`` = 2) [m^dim]."""
    radii = np.asarray(radii, float)
    return float(np.sum(4 / 3 * np.pi * radii**3) if dim == 3 else np.sum(np.pi * radii**2))


def solid_fraction(radii, region) -> float:
    """Solid volume (area in 2D) of the particles over the region's volume (area)."""
    return solid_volume(radii, region.dim) / region.volume
