"""Host-side driver of controlled tests: stages of :func:`jaxdem.lab.control.lab_step` in ``lax.scan`` chunks.

Like :func:`jaxdem.run` (whose reallocation it reuses): the loop runs on the
device in chunks, the host checks the error flags after each chunk, and a
neighbour-list overflow (or a cell grid made too fine by a shrinking cell)
reallocates the list and re-runs the chunk. A stage ends after ``n_steps``
or, earlier, when its ``until`` predicate holds on a record (e.g. the target
stress reached in equilibrium).

Each record holds the sample's state of stress and deformation (see
:data:`RECORDED`); :func:`jaxdem.lab.results.to_dataset` turns the records
into the stress path.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import NEIGHBOUR_OVERFLOW, SimulationError
from ..neighbours import capacity_overflow, grown_capacity
from ..simulate import count_reallocation, reallocate, recorded_loop
from .control import LabState, Stage, lab_step, start
from .stress import box_extent, kinetic_stress

log = logging.getLogger("jaxdem")

#: fields of each record
RECORDED = ("time", "stress", "contact_stress", "kinetic_stress", "shape", "velocity_gradient", "contacts", "unbalanced")


def _observe(lab: LabState, stage: Stage) -> dict:
    state, m = lab.sim.state, lab.measurement
    if state.cell is not None:
        shape, lg = state.cell.shape, state.cell.velocity_gradient
    else:
        shape = jnp.diag(box_extent(state.walls))
        lg = jnp.diag(state.walls.velocity[1::2].diagonal() / box_extent(state.walls))
    return {
        "time": lab.sim.time, "stress": m.stress, "contact_stress": m.contact_stress, "kinetic_stress": kinetic_stress(state),
        "shape": shape, "velocity_gradient": lg, "contacts": m.contacts, "unbalanced": m.unbalanced,
    }


@partial(jax.jit, static_argnames=("n_records", "every"))
def _lab_chunk(system, stage: Stage, lab: LabState, n_records: int, every: int, n_run):
    """``n_run`` records of ``every`` steps in a program with room for ``n_records`` (:func:`jaxdem.simulate.recorded_loop`)."""
    def advance(s):
        return jax.lax.scan(lambda c, _: (lab_step(system, stage, c), None), s, None, length=every)[0]

    return recorded_loop(advance, lambda s: _observe(s, stage), lab, n_records, n_run)


def begin(system, sim) -> LabState:
    """A :class:`~jaxdem.lab.control.LabState` for an initialised simulation (``jaxdem.init``)."""
    if sim.state.cell is None:
        from .control import check_box

        if sim.state.walls is None:
            raise ValueError("a controlled test needs a periodic State.cell or a closed wall box (jaxdem.box_walls)")
        check_box(sim.state.walls)
    return start(system, sim)


def run_stage(
    system,
    lab: LabState,
    stage: Stage,
    n_steps: int,
    record_every: int,
    until: Callable[[dict], bool] | None = None,
    records_per_chunk: int = 10,
) -> tuple[LabState, dict]:
    """Run one stage; returns the final state and the records (host arrays, leading time axis).

    Args:
      n_steps: the most steps the stage runs (a multiple of ``record_every``).
      until: optional predicate on the latest record (a dict of host arrays);
        the stage stops after the first chunk whose last record satisfies it.
    """
    if n_steps <= 0 or record_every <= 0 or n_steps % record_every:
        raise ValueError(f"n_steps ({n_steps}) must be a positive multiple of record_every ({record_every})")
    if len(stage.stress_controlled) != lab.sim.state.dim:
        raise ValueError(f"Stage has {len(stage.stress_controlled)} axes but the scene is {lab.sim.state.dim}-dimensional")
    total = n_steps // record_every
    done, extra, extra_pairs, extra_walls, extra_cells, chunks, per_chunk, retries = 0, 0, 0, 0, 0, [], records_per_chunk, 0
    while done < total:
        n = min(per_chunk, total - done)  # the last chunk reuses the full chunks' program
        new, obs = _lab_chunk(system, stage, lab, per_chunk, record_every, n)
        obs = jax.tree.map(lambda a: a[:n], obs)
        code = int(new.sim.error)
        if code & NEIGHBOUR_OVERFLOW:
            retries = count_reallocation(retries, lab.sim, new.sim)
            if capacity_overflow(new.sim.neighbours):  # a row, a cell or the pair table is full: more slots
                extra, extra_pairs, extra_walls, extra_cells = grown_capacity(new.sim.neighbours, extra, extra_pairs, extra_walls, extra_cells)
            else:  # the cell shrank past the grid's margin within the chunk: shorter chunks
                if n == 1:
                    raise RuntimeError(
                        f"the neighbour grid became too fine within one record ({record_every} steps); "
                        "lower record_every or the stage's max_rate"
                    )
                per_chunk = max(1, n // 2)
            log.info("lab: neighbour list overflow: reallocating (K + %d, %d records per chunk) and re-running the chunk", extra, per_chunk)
            lab = lab.replace(sim=reallocate(lab.sim, extra, extra_pairs, extra_walls, extra_cells))
            continue
        retries = 0
        if code:
            raise SimulationError(code, int(new.sim.error_step), int(new.sim.error_particle))
        lab = new
        chunks.append(jax.tree.map(np.asarray, obs))
        done += n
        if until is not None and until({k: v[-1] for k, v in chunks[-1].items()}):
            break
    return lab, {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}


def run_stages(system, lab: LabState, stages, record_every: int) -> tuple[LabState, dict]:
    """Run ``stages``, a sequence of ``(Stage, n_steps)`` or ``(Stage, n_steps, until)``; records concatenated
    with a ``stage`` index."""
    parts = []
    for number, spec in enumerate(stages):
        stage, n_steps, until = (tuple(spec) + (None,))[:3]
        lab, rec = run_stage(system, lab, stage, n_steps, record_every, until)
        rec["stage"] = np.full(len(rec["time"]), number)
        parts.append(rec)
    return lab, {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def converged(stage: Stage, stress_tolerance: float = 0.01, unbalanced_tolerance: float = 0.01) -> Callable[[dict], bool]:
    """An ``until`` predicate: every stress-controlled axis within ``stress_tolerance`` (relative) of its
    target and the unbalanced-force ratio below ``unbalanced_tolerance``."""
    mask = np.asarray(stage.stress_controlled)
    target = np.asarray(stage.stress)

    def done(record: dict) -> bool:
        sigma = np.diagonal(record["stress"])
        ok = np.all(np.abs(sigma[mask] - target[mask]) <= stress_tolerance * target[mask])
        return bool(ok and record["unbalanced"] < unbalanced_tolerance)

    return done
