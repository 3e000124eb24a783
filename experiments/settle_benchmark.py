"""The settle benchmark (shared/BENCHMARKS.md) with jaxdem, float32 and float64.

    python experiments/settle_benchmark.py 8 16        # lattice sizes a (N = 2 a^3)
    python experiments/settle_benchmark.py 16 --precision 32 --steps 20000

Writes one JSON line per run to experiments/results/settle.jsonl: loop time
of the 20,000 steps (compile time measured separately), particle-steps per
second, and the code-independent final-state summary of the peers' post.py
(mean/max height, coordination from positive overlaps, kinetic energy).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

import jaxdem as jd  # noqa: E402
from jaxdem import scenes, simulate  # noqa: E402


def summarize(state, width):
    """Same quantities as shared/peers/settle/post.py."""
    x = np.asarray(state.position, dtype=float)
    v = np.asarray(state.velocity, dtype=float)
    w = np.asarray(state.angular_velocity, dtype=float)
    r = np.asarray(state.radius, dtype=float)
    m = np.asarray(state.mass, dtype=float)
    pairs = cKDTree(x).query_pairs(2.0 * r.max(), output_type="ndarray")
    dist = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    npp = int(np.sum(r[pairs[:, 0]] + r[pairs[:, 1]] - dist > 0))
    return dict(
        N=len(r), zmean=float(x[:, 2].mean()), zmax=float(x[:, 2].max()),
        ke_trans=float(np.sum(0.5 * m * np.sum(v * v, 1))), ke_rot=float(np.sum(0.5 * 0.4 * m * r * r * np.sum(w * w, 1))),
        cn_pp=2.0 * npp / len(r),
    )


def run_one(a: int, precision: int, steps: int, chunk: int, capacity: int, pairs: float = 3.75, wall_pairs: float = 0.35,
            cells: int = scenes.SETTLED_CELL_CAPACITY, skin: float = 0.2):
    dtype = jnp.float64 if precision == 64 else jnp.float32
    # size the list once for the settled pack instead of overflowing as it forms (LIGGGHTS' neigh_modify): 16
    # slots per row, 3.75 listed pairs per particle in the compact pair table (the settled 8k pack lists 3.39-3.42 N; the
    # settled 31k pack 3.6 N: 112,437 at step 20,000 in float32), and
    # 0.35 N particle-wall pairs within the skin (0.28 N at the start, 0.19 N settled), 6 places per grid cell (the
    # 31k float32 bed filled one of the estimated 5 at step ~7,000); a table that overflows is
    # reallocated and its chunk re-run (in the loop time; the row's P and Q then differ from the request)
    n = 2 * a**3
    system, state, search = scenes.settle(a, dtype=dtype, row_capacity=capacity, pair_capacity=int(pairs * n), wall_capacity=int(wall_pairs * n),
                                           cell_capacity=cells, skin=skin * scenes.SETTLE_RADIUS)
    sim = jd.init(system, state, search)
    # compile time: the chunk compiled ahead of time on its own
    t0 = time.perf_counter()
    simulate._chunk.lower(system, sim, n_records=1, every=chunk, fields=(), n_run=1).compile()
    compile_s = time.perf_counter() - t0
    # warm-up: let jit compile and run the chunk once from the initial state (result discarded)
    warm, _ = jd.run(system, sim, chunk, record_every=chunk, records_per_chunk=1)
    jax.block_until_ready(warm.state.position)
    t0 = time.perf_counter()
    sim, _ = jd.run(system, sim, steps, record_every=chunk, records_per_chunk=1)
    jax.block_until_ready(sim.state.position)
    loop = time.perf_counter() - t0  # includes re-runs after a neighbour-list overflow, if any
    out = dict(
        code="jaxdem", version=jd.__version__, precision=precision, a=a, steps=steps, chunk=chunk, skin_over_R=skin,
        compile_s=round(compile_s, 2), loop_s=round(loop, 2), particle_steps_per_s=state.count * steps / loop,
        K=int(sim.neighbours.idx.shape[1]), C=int(sim.neighbours.cell_capacity), P=sim.neighbours.pairs.capacity, Q=sim.neighbours.walls.capacity, date=datetime.date.today().isoformat(), machine=platform.processor() or platform.machine(),
        jax=jax.__version__, devices=str(jax.devices()),
    )
    out.update(summarize(sim.state, a * scenes.SETTLE_SPACING))
    return out


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("sizes", type=int, nargs="+")
    p.add_argument("--precision", type=int, nargs="+", default=[32, 64])
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--chunk", type=int, default=1_000)
    p.add_argument("--capacity", type=int, default=16, help="row slots K of the neighbour list")
    p.add_argument("--pairs", type=float, default=3.75, help="pair-table capacity per particle")
    p.add_argument("--wall-pairs", type=float, default=0.35, help="wall-table capacity per particle")
    p.add_argument("--cells", type=int, default=scenes.SETTLED_CELL_CAPACITY, help="places per grid cell")
    p.add_argument("--skin", type=float, default=0.2, help="neighbour skin in radii (the peers' decks: 0.2)")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "settle.jsonl"))
    args = p.parse_args(argv)
    for a in args.sizes:
        for precision in args.precision:
            res = run_one(a, precision, args.steps, args.chunk, args.capacity, args.pairs, args.wall_pairs, args.cells, args.skin)
            line = json.dumps(res)
            print(line, flush=True)
            with open(args.out, "a") as f:
                f.write(line + "\n")


if __name__ == "__main__":
    sys.exit(main())
