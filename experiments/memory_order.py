"""Does the particles' order in memory matter for the step? (issue 8: spatial sorting)

    python experiments/memory_order.py 25 --steps0 12000     # N = 2 a^3 = 31,250, state at step 12,000
    python experiments/memory_order.py 16 --steps0 6000      # 8,192

Runs the settle scene (float64 unless --precision 32) to ``steps0``, caches
that state in the temporary directory, then re-initialises it in four memory
orders (as the lattice stored it, random, Z-order of cells of one diameter
via ``jaxdem.specimen.generate.spatial_order``, slabs of one diameter sorted
in y and x) and times 200-step scans of each, alternated in one process;
prints the fastest and the median per order (docs/performance.md,
fifteenth session).
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxdem as jd  # noqa: E402
from _settled import settled_state  # noqa: E402
from jaxdem import simulate  # noqa: E402
from jaxdem.specimen.generate import spatial_order  # noqa: E402

FIELDS = ("position", "velocity", "angular_velocity", "force", "torque", "radius", "mass", "inertia", "material", "driven")


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("a", type=int)
    p.add_argument("--precision", type=int, default=64, choices=(32, 64))
    p.add_argument("--steps0", type=int, default=12_000)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--reps", type=int, default=6)
    args = p.parse_args(argv)
    n = 2 * args.a**3
    system, settled, search = settled_state(args.a, args.precision, args.steps0)
    x, r = np.asarray(settled.position), np.asarray(settled.radius)
    d = 2.0 * float(r.max())
    orders = {"stored": np.arange(n), "random": np.random.default_rng(0).permutation(n), "z-order": spatial_order(x, radii=r),
              "z-slabs": np.lexsort((x[:, 0], x[:, 1], np.floor(x[:, 2] / d)))}
    runs = {}
    for name, perm in orders.items():
        sim = jd.init(system, settled.replace(**{f: jnp.asarray(np.asarray(getattr(settled, f))[perm]) for f in FIELDS}), search)
        f = jax.jit(lambda s: simulate.rollout(system, s, args.steps)).lower(sim).compile()
        assert int(f(sim).error) == 0
        runs[name] = (f, sim, [])
    names = list(runs)
    for k in range(args.reps):
        for name in names if k % 2 == 0 else names[::-1]:
            f, sim, t = runs[name]
            t0 = time.perf_counter()
            jax.block_until_ready(f(sim).state.position)
            t.append((time.perf_counter() - t0) / args.steps * 1e3)
    for name in names:
        t = sorted(runs[name][2])
        print(f"N = {n}, float{args.precision}, step {args.steps0}: {name:8s} fastest {t[0]:.3f}  median {t[len(t) // 2]:.3f} ms/step")


if __name__ == "__main__":
    main()
