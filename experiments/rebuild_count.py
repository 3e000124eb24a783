"""How often the settle scene rebuilds its neighbour list, under the rebuild test of jaxdem and the classic one.

    python experiments/rebuild_count.py 8 --steps 20000 --precision 32

The classic Verlet test rebuilds once some particle has moved skin / 2 since the build (LIGGGHTS'
``neigh_modify check yes``). jaxdem's (:func:`jaxdem.neighbours.needs_rebuild`) rebuilds the pair list once no
common translation keeps every displacement within skin / 2, and a wall table once max |u| + max |d_wall|
exceeds the skin. Both are exact. Prints one JSON line per test: the rebuilds in each block of steps, the total,
the loop time, and the final state's statistics (the same as settle_benchmark.py's).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import jaxdem as jd  # noqa: E402
from jaxdem import neighbours as nl, scenes, simulate  # noqa: E402

sys.path.insert(0, __import__("os").path.dirname(__file__))
from settle_benchmark import summarize  # noqa: E402


def classic(nb, position, walls=None, radius=None):
    """The classic test: some particle or wall has moved skin / 2 since the build."""
    return nl._moved_beyond(position - nb.reference_position, 0.5 * nb.skin) | nl._walls_moved(nb, walls, radius)


def counted_steps(system, sim, n_steps: int, stale_test):
    """``n_steps`` steps of :func:`simulate.advance`, rebuilding when ``stale_test`` says so; (sim, rebuilds)."""
    def body(carry, _):
        s, count = carry
        d = simulate._drifted(system, s)
        stale = stale_test(s.neighbours, d.position, d.walls, d.radius)
        s = jax.lax.cond(stale, lambda s: simulate.advance(system, s, "rebuild")[0], lambda s: simulate.advance(system, s, "keep")[0], s)
        return (s, count + stale.astype(jnp.int32)), None

    return jax.lax.scan(body, (sim, jnp.int32(0)), None, length=n_steps)[0]


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("a", type=int, help="lattice size (N = 2 a^3)")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--block", type=int, default=1_000)
    p.add_argument("--precision", type=int, default=32, choices=(32, 64))
    args = p.parse_args(argv)
    dtype = jnp.float64 if args.precision == 64 else jnp.float32
    n = 2 * args.a**3
    for name, test in (("jaxdem", nl.needs_rebuild), ("classic", classic)):
        system, state, search = scenes.settle(args.a, dtype=dtype, row_capacity=16, pair_capacity=int(3.75 * n), wall_capacity=int(0.35 * n))
        sim = jd.init(system, state, search)
        run = jax.jit(lambda s: counted_steps(system, s, args.block, test))
        blocks, t0 = [], time.perf_counter()
        for _ in range(args.steps // args.block):
            sim, count = run(sim)
            if bool(sim.neighbours.did_buffer_overflow):
                raise SystemExit("the list overflowed: raise the capacities")
            blocks.append(int(count))
        out = dict(test=name, a=args.a, N=n, precision=args.precision, steps=args.steps, rebuilds=sum(blocks), per_block=blocks,
                   block=args.block, loop_s=round(time.perf_counter() - t0, 2), error=int(sim.error))
        out.update(summarize(sim.state, args.a * scenes.SETTLE_SPACING))
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    sys.exit(main())
