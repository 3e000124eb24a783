"""In-process A/B of a module flag on the settled settle scene (issue 8: measuring a change to the step)

    python experiments/flag_ab.py 25 --flag forces.PAIR_BLOCK --values 16384,8192            # 31,250 spheres, float64
    python experiments/flag_ab.py 25 --steps0 20000 --flag forces.SKIP_EMPTY_BLOCKS --values True,False --precision 32
    python experiments/flag_ab.py 25 --runner --steps 500 --flag neighbours.NEAR_SKIN --values None,0.25,0.125

Sets ``jaxdem.<module>.<FLAG>`` to each value in turn, calls ``jax.clear_caches()`` (``simulate``'s jitted
pieces would otherwise keep the first value's trace, the pitfall of docs/performance.md's twenty-fifth session),
compiles a ``steps``-step rollout from the settle scene's state at ``steps0`` (cached, ``_settled.py``), checks
that the trajectories agree (printed: the largest position difference from the first value's run), and times
the rollouts alternated in one process (fastest and median per value). The process-to-process spread on this
machine (+-20 %, docs/performance.md) is larger than most changes, so only such alternated figures compare.
Also prints the pair table's listed pairs per block. The twenty-sixth session's variants
(``experiments/results/session26/*.diff``, applied with ``git apply``) add the flags they were measured with.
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
import ast  # noqa: E402
import importlib  # noqa: E402

from jaxdem import forces, neighbours, simulate  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("a", type=int)
    p.add_argument("--precision", type=int, default=64, choices=(32, 64))
    p.add_argument("--steps0", type=int, default=20_000)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--reps", type=int, default=10)
    p.add_argument("--flag", required=True, help="module.NAME in jaxdem, e.g. forces.PAIR_BLOCK")
    p.add_argument("--values", required=True, help="comma-separated Python literals")
    p.add_argument("--runner", action="store_true", help="time the runner's chunk (simulate._chunk, the path jd.run takes: "
                   "the list's decisions between steps) instead of simulate.rollout (a scan, differentiable)")
    args = p.parse_args(argv)
    system, settled, search = settled_state(args.a, args.precision, args.steps0)
    sim = jd.init(system, settled, search)
    table = neighbours.pairs_of(sim.neighbours)
    listed = np.asarray(table.slot) < sim.neighbours.idx.size
    blocks = -(-len(listed) // forces.PAIR_BLOCK)
    per_block = np.pad(listed, (0, blocks * forces.PAIR_BLOCK - len(listed))).reshape(blocks, -1).sum(1)
    print(f"N = {settled.position.shape[0]}, float{args.precision}, step {args.steps0}: {table.capacity} table entries, "
          f"{int(listed.sum())} listed; per block {per_block.tolist()}")
    module_name, flag = args.flag.rsplit(".", 1)
    module = importlib.import_module(f"jaxdem.{module_name}")
    default = getattr(module, flag)
    runs = {}
    for name in args.values.split(","):
        setattr(module, flag, ast.literal_eval(name))
        jax.clear_caches()  # simulate's jitted pieces would otherwise keep the first variant's trace
        sim = jd.init(system, settled, search)  # allocated now: reads a flag that fixes the lists' layout
        t0 = time.perf_counter()
        if args.runner:
            f = jax.jit(lambda s: simulate._chunk(system, s, 1, args.steps, (), 1)[0]).lower(sim).compile()
        else:
            f = jax.jit(lambda s: simulate.rollout(system, s, args.steps)).lower(sim).compile()  # traced now: reads the flag
        end = f(sim)
        assert int(end.error) == 0
        runs[name] = (f, end, [], time.perf_counter() - t0, sim)
    setattr(module, flag, default)
    first = next(iter(runs.values()))[1]
    names = list(runs)
    for k in range(args.reps):
        for name in names if k % 2 == 0 else names[::-1]:
            f, _, t, _, sim = runs[name]
            t0 = time.perf_counter()
            jax.block_until_ready(f(sim).state.position)
            t.append((time.perf_counter() - t0) / args.steps * 1e3)
    for name in names:
        f, end, t, compile_s, _ = runs[name]
        t = sorted(t)
        dx = float(jnp.abs(end.state.position - first.state.position).max())
        print(f"  {flag} = {name:>8s}: fastest {t[0]:.3f}  median {t[len(t) // 2]:.3f} ms/step  (compile {compile_s:.1f} s, "
              f"max |x - x_first| {dx:.1e} m)")


if __name__ == "__main__":
    main()
