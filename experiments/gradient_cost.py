"""Time and memory of a gradient against a forward run (issue item 1), on notebook (b)'s drained biaxial test.

Reverse mode (``jax.grad`` of a scalar loss w.r.t. ln E and mu) with and without
``jax.checkpoint`` on each block of ``record_every`` steps, and forward mode
(``jax.jacfwd``, 2 tangents), against the forward run: warm wall time (fastest
of 3) and XLA's temporary buffer size of the compiled program
(``memory_analysis().temp_size_in_bytes``), for two rollout lengths.

    python experiments/gradient_cost.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
jax.config.update("jax_enable_x64", True)


def main(argv=None):
    from kharaz_fit import best_time
    from twin_triaxial import P0, specimen

    from jaxdem.calibrate.labtest import drained_triaxial_curves

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results" / "gradient_cost"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n, lengths, every = (16, [400, 800], 50) if args.quick else (64, [1200, 4800], 100)
    system, lab = specimen(n)
    rows = []
    for n_shear in lengths:
        for checkpoint in (True, False):
            def loss(x, checkpoint=checkpoint, n_shear=n_shear):
                mats = system.materials.replace(young=jnp.exp(x[0])[None], friction=jnp.reshape(x[1], (1, 1)))
                s = system.replace(materials=mats)
                c = drained_triaxial_curves(s, lab, P0, 6.0, 200, n_shear, every, checkpoint=checkpoint)
                return jnp.mean(c["stress_ratio"] ** 2)

            x = jnp.array([jnp.log(1e8), 0.3])
            fns = {"forward": jax.jit(loss), "grad (reverse)": jax.jit(jax.grad(loss)), "jacfwd (2 tangents)": jax.jit(jax.jacfwd(loss))}
            for name, fn in fns.items():
                if name != "grad (reverse)" and not checkpoint:
                    continue  # checkpointing only changes reverse mode
                mem = fn.lower(x).compile().memory_analysis().temp_size_in_bytes
                rows.append({"steps": 200 + n_shear, "mode": name, "checkpoint": checkpoint, "seconds": best_time(fn, x, repeats=3),
                             "temp_MB": mem / 1e6})
                print(rows[-1], flush=True)
    for r in rows:
        base = next(q for q in rows if q["steps"] == r["steps"] and q["mode"] == "forward")
        r["time_in_forward_runs"] = r["seconds"] / base["seconds"]
    summary = {"particles": n, "record_every": every, "rows": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
