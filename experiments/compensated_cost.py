"""What compensated positions cost per step (jaxdem.compensated; docs/performance.md, "Cost of each feature").

    python experiments/compensated_cost.py 16            # 8,192 spheres, float32, the settle state at step 12,000
    python experiments/compensated_cost.py 8 --steps0 3000

The settle scene in float32 near the origin (where it does not need them), its
state at ``steps0`` (cached, ``_settled.py``), run ``steps`` steps with plain and
with compensated positions, alternated in one process; prints the fastest and
the median ms per step of each and how far the two runs' positions end apart.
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
from jaxdem import compensated  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("a", type=int)
    p.add_argument("--steps0", type=int, default=12_000)
    p.add_argument("--steps", type=int, default=1_000)
    p.add_argument("--reps", type=int, default=8)
    args = p.parse_args(argv)
    system, settled, search = settled_state(args.a, 32, args.steps0)
    state = jax.tree_util.tree_map(jnp.asarray, settled)
    sims = {"plain": jd.init(system, state, search), "compensated": jd.init(system, compensated.enable(state), search)}
    ends, times = {}, {name: [] for name in sims}
    for name, sim in sims.items():  # compile (the same chunk length as the timed runs)
        ends[name] = jd.run(system, sim, args.steps)[0]
    for k in range(args.reps):
        for name in (list(sims) if k % 2 == 0 else list(sims)[::-1]):
            t0 = time.perf_counter()
            out, _ = jd.run(system, sims[name], args.steps)
            jax.block_until_ready(out.state.position)
            times[name].append((time.perf_counter() - t0) / args.steps * 1e3)
    n = state.count
    gap = np.abs(compensated.exact_position(ends["compensated"].state) - np.asarray(ends["plain"].state.position, np.float64)).max()
    print(f"N = {n}, float32, settle state at step {args.steps0}, {args.steps} steps x {args.reps}:")
    for name, t in times.items():
        t = sorted(t)
        print(f"  {name:12s} fastest {t[0]:.3f}  median {t[len(t) // 2]:.3f} ms/step")
    print(f"  largest position difference after {args.steps} steps: {gap:.2e} m ({gap / float(state.radius.min()):.1e} R)")


if __name__ == "__main__":
    main()
