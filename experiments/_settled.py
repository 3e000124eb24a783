"""The settle scene at a chosen step, cached on disk, for in-process A/B timings of the step
(``memory_order.py``, ``pair_blocks.py``)."""

from __future__ import annotations

import math
import pickle
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp

import jaxdem as jd
from jaxdem import scenes


def settled_state(a: int, precision: int, steps0: int):
    """``(system, state, search)``: the settle scene of N = 2 a^3 spheres, sized for its settled bed, and its
    state after ``steps0`` steps (run once, then read from the temporary directory)."""
    n = 2 * a**3
    system, state, search = scenes.settle(a, dtype=jnp.float64 if precision == 64 else jnp.float32, row_capacity=16,
                                          pair_capacity=int(3.75 * n), wall_capacity=int(0.35 * n))
    cache = Path(tempfile.gettempdir()) / f"jaxdem_settle_state_{a}_f{precision}_{steps0}.pkl"
    if cache.exists():
        return system, pickle.loads(cache.read_bytes()), search
    sim, _ = jd.run(system, jd.init(system, state, search), steps0, record_every=math.gcd(steps0, 1000), records_per_chunk=1)
    settled = jax.device_get(sim.state)
    cache.write_bytes(pickle.dumps(settled))
    return system, settled, search
