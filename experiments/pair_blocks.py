"""Which block size should a large pair table be evaluated in? (issue 8: fusion of the contact pass)

    python experiments/pair_blocks.py 25 --blocks 16384,12288,8192,4096,0            # 31,250 spheres, float64
    python experiments/pair_blocks.py 25 --precision 32 --blocks 16384,12288,8192
    python experiments/pair_blocks.py 16 --steps0 6000 --from-block --blocks 0,16384  # 8,192: blocks below the threshold
    python experiments/pair_blocks.py 25 --precision 32 --steps0 2000 --blocks 16384,16384n  # blocks of padding skipped or not

Runs the settle scene to ``steps0`` (the settled state is cached in the
temporary directory, shared with ``experiments/memory_order.py``), then
compiles a 200-step scan per block size by setting
``jaxdem.forces.PAIR_BLOCK`` before tracing (0: the whole table in one
evaluation), checks that the trajectories agree, and times the scans
alternated in one process; prints the fastest and the median per block size
(docs/performance.md and docs/design.md, "Large pair tables are evaluated in
blocks", sixteenth session). ``--from-block`` blocks any table of more than one
block (``PAIR_BLOCKS_FROM`` = the block), to measure the loop below its threshold. A
block size written with an ``n`` (``16384n``) evaluates the blocks of padding
only too (``forces.SKIP_EMPTY_BLOCKS`` off; eighteenth session).
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import jaxdem as jd  # noqa: E402
from _settled import settled_state  # noqa: E402
from jaxdem import forces, neighbours, simulate  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("a", type=int)
    p.add_argument("--precision", type=int, default=64, choices=(32, 64))
    p.add_argument("--steps0", type=int, default=12_000)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--reps", type=int, default=8)
    p.add_argument("--blocks", default="16384,8192,0")
    p.add_argument("--from-block", action="store_true")
    args = p.parse_args(argv)
    n = 2 * args.a**3
    system, settled, search = settled_state(args.a, args.precision, args.steps0)
    sim = jd.init(system, settled, search)
    print(f"N = {n}, float{args.precision}, step {args.steps0}: pair table of {neighbours.pairs_of(sim.neighbours).capacity} pairs")
    default = (forces.PAIR_BLOCK, forces.PAIR_BLOCKS_FROM, forces.SKIP_EMPTY_BLOCKS)
    runs = {}
    for name in args.blocks.split(","):
        block = int(name.rstrip("n"))
        forces.SKIP_EMPTY_BLOCKS = not name.endswith("n")
        if block == 0:
            forces.PAIR_BLOCKS_FROM = 1 << 62  # never in blocks
        else:
            forces.PAIR_BLOCK = block
            forces.PAIR_BLOCKS_FROM = block if args.from_block else default[1]
        t0 = time.perf_counter()
        f = jax.jit(lambda s: simulate.rollout(system, s, args.steps)).lower(sim).compile()  # traced now: reads PAIR_BLOCK
        end = f(sim)
        assert int(end.error) == 0
        runs[name] = (f, end, [], time.perf_counter() - t0)
    forces.PAIR_BLOCK, forces.PAIR_BLOCKS_FROM, forces.SKIP_EMPTY_BLOCKS = default
    first = next(iter(runs.values()))[1].state.position
    names = list(runs)
    for k in range(args.reps):
        for block in names if k % 2 == 0 else names[::-1]:
            f, _, t, _ = runs[block]
            t0 = time.perf_counter()
            jax.block_until_ready(f(sim).state.position)
            t.append((time.perf_counter() - t0) / args.steps * 1e3)
    for block in names:
        f, end, t, compile_s = runs[block]
        t = sorted(t)
        label = "whole" if block == "0" else block
        print(f"  blocks of {label:>6s}: fastest {t[0]:.3f}  median {t[len(t) // 2]:.3f} ms/step  (compile {compile_s:.1f} s, "
              f"max |x - x_first| {float(jnp.abs(end.state.position - first).max()):.1e} m)")


if __name__ == "__main__":
    main()
