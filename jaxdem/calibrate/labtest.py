"""A laboratory test as one pure function: stages of :func:`jaxdem.lab.control.lab_step` under ``lax.scan``.

The host-side runner (:mod:`jaxdem.lab.runner`) checks error flags, reallocates
the neighbour list and stops stages on a predicate; none of that can be
differentiated. :func:`lab_rollout` is its pure counterpart for ``grad``,
``jvp`` and ``vmap``: fixed stage lengths, no reallocation (allocate the
neighbour list with headroom), the same records as the runner
(:data:`jaxdem.lab.runner.RECORDED`), optionally with windowed
backpropagation (:func:`jaxdem.calibrate.gradients.windowed_scan`).

Strains follow :mod:`jaxdem.lab.results`: log strains of the cell or box,
compression positive, eps_a = -ln(h_aa / h_aa,0); q and p from
:func:`jaxdem.lab.stress.invariants` (2D: q = sigma_1 - sigma_2).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..lab.control import LabState, Stage, lab_step
from ..lab.runner import _observe
from ..lab.stress import invariants
from .gradients import windowed_scan


def lab_rollout(system, lab: LabState, stages: Sequence[tuple[Stage, int]], record_every: int, window: int | None = None,
                checkpoint: bool = True) -> tuple[LabState, dict]:
    """Run ``stages`` (``(Stage, n_steps)`` pairs) purely; returns the final state and the records.

    Records have a leading axis over all record points of all stages, each
    ``record_every`` steps, and a ``stage`` index. ``window`` is the truncation
    length of windowed backpropagation (``None``: exact gradients).
    """
    parts = []
    for number, (stage, n_steps) in enumerate(stages):
        if len(stage.stress_controlled) != lab.sim.state.dim:
            raise ValueError(f"stage {number}: Stage has {len(stage.stress_controlled)} axes but the scene is {lab.sim.state.dim}-dimensional")
        lab, rec = windowed_scan(lambda c, stage=stage: lab_step(system, stage, c), lab, int(n_steps), record_every,
                                 lambda c, stage=stage: _observe(c, stage), window, checkpoint)
        rec["stage"] = jnp.full(rec["time"].shape, number)
        parts.append(rec)
    return lab, jax.tree.map(lambda *a: jnp.concatenate(a), *parts)


def curves(records: dict, reference_shape) -> dict:
    """Strains and stress invariants of :func:`lab_rollout` records (jit- and grad-able).

    Returns ``axial_strain``, ``volumetric_strain``, ``p``, ``q`` and ``stress_ratio`` (q/p), each (T,).
    """
    h = records["shape"]
    diag, diag0 = jnp.diagonal(h, axis1=-2, axis2=-1), jnp.diagonal(jnp.asarray(reference_shape))
    inv = invariants(records["stress"])
    tiny = jnp.finfo(inv.p.dtype).tiny
    return {
        "axial_strain": -jnp.log(diag[:, -1] / diag0[-1]),
        "volumetric_strain": -jnp.sum(jnp.log(diag / diag0), axis=-1),
        "p": inv.p,
        "q": inv.q,
        "stress_ratio": inv.q / jnp.maximum(inv.p, tiny),
    }


def drained_triaxial_curves(system, lab: LabState, pressure, axial_rate, n_consolidate: int, n_shear: int, record_every: int,
                            window: int | None = None, max_rate=None, checkpoint: bool = True) -> dict:
    """Re-consolidate to ``pressure`` (servo on every axis), then drained triaxial (biaxial in 2D) compression.

    Pure and differentiable in everything the system and ``lab`` hold (E, nu,
    mu, e, damping, the specimen) and in the loading (``pressure``,
    ``axial_rate`` may be tracers). The specimen ``lab`` is a geometry made
    once (e.g. by :func:`jaxdem.lab.scenes.consolidate`); the isotropic stage
    brings it to equilibrium at ``pressure`` with *this* system's parameters,
    so a stiffer E starts the shearing from smaller overlaps, as in a
    laboratory specimen consolidated before shearing.

    ``pressure`` and ``axial_rate`` (a magnitude: the shearing is a compression) and ``max_rate`` must be
    finite and > 0 (checked when they are concrete).

    Returns the shearing stage's :func:`curves` (strains from its start), each (n_shear // record_every,).
    """
    from .._validate import require
    from ..lab.control import start

    positive = lambda v: np.isfinite(v) & (v > 0)
    require("pressure", pressure, positive, "finite and > 0 Pa")
    require("axial_rate", axial_rate, positive, "finite and > 0 1/s (a magnitude: compression positive)")
    if max_rate is not None:
        require("max_rate", max_rate, positive, "finite and > 0 1/s")
    if isinstance(record_every, bool) or int(record_every) != record_every or record_every < 1:
        raise ValueError(f"record_every must be a positive integer; got {record_every!r}")
    for name, n in (("n_consolidate", n_consolidate), ("n_shear", n_shear)):
        if isinstance(n, bool) or int(n) != n or n < 1 or n % record_every:
            raise ValueError(f"{name} must be a positive multiple of record_every ({record_every}); got {n!r}")

    dim = lab.sim.state.dim
    mask = (True,) * dim
    iso = Stage(mask, jnp.zeros((dim, dim)), jnp.full((dim,), pressure, dtype=float), jnp.asarray(max_rate or 10 * abs(axial_rate), dtype=float),
                jnp.asarray(0.5))
    rate = jnp.zeros((dim, dim)).at[-1, -1].set(-jnp.abs(axial_rate))
    shear = Stage((True,) * (dim - 1) + (False,), rate, jnp.full((dim,), pressure, dtype=float), iso.max_rate, jnp.asarray(0.5))
    lab = start(system, lab.sim)
    lab, _ = lab_rollout(system, lab, [(iso, n_consolidate)], record_every, window, checkpoint)
    h0 = lab.sim.state.cell.shape if lab.sim.state.cell is not None else None
    if h0 is None:
        from ..lab.stress import box_extent

        h0 = jnp.diag(box_extent(lab.sim.state.walls))
    lab, rec = lab_rollout(system, lab, [(shear, n_shear)], record_every, window, checkpoint)
    return curves(rec, h0)
