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
