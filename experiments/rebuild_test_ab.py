"""A/B of the rebuild test in the real runner (``jd.run``, rebuilds between steps): jaxdem's test against the
classic one (some particle or wall moved skin / 2), on the whole settle benchmark, alternated in one process.

    python experiments/rebuild_test_ab.py 16 --precision 32 64 --repeats 2

Prints one JSON line per run: the test, the loop time of the steps (compilation and a warm-up chunk excluded)
and the final mean height (experiments/rebuild_count.py counts the rebuilds).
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
from jaxdem import neighbours as nl, scenes  # noqa: E402

sys.path.insert(0, __import__("os").path.dirname(__file__))
from rebuild_count import classic  # noqa: E402

JAXDEM = nl.needs_rebuild


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("a", type=int)
    p.add_argument("--precision", type=int, nargs="+", default=[32, 64])
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args(argv)
    n = 2 * args.a**3
    for precision in args.precision:
        dtype = jnp.float64 if precision == 64 else jnp.float32
        for _ in range(args.repeats):
            for name, test in (("jaxdem", JAXDEM), ("classic", classic)):
                nl.needs_rebuild = test
                jax.clear_caches()
                system, state, search = scenes.settle(args.a, dtype=dtype, row_capacity=16, pair_capacity=int(3.75 * n), wall_capacity=int(0.35 * n))
                sim = jd.init(system, state, search)
                warm, _ = jd.run(system, sim, 1000, record_every=1000, records_per_chunk=1)  # compiles the chunk
                jax.block_until_ready(warm.state.position)
                t0 = time.perf_counter()
                end, _ = jd.run(system, sim, args.steps, record_every=1000, records_per_chunk=1)
                jax.block_until_ready(end.state.position)
                print(json.dumps(dict(test=name, a=args.a, precision=precision, steps=args.steps, loop_s=round(time.perf_counter() - t0, 2),
                                      zmean=float(end.state.position[:, 2].mean()), error=int(end.error))), flush=True)
    nl.needs_rebuild = JAXDEM


if __name__ == "__main__":
    sys.exit(main())
