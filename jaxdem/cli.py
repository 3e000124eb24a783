"""``jaxdem`` command line.

    jaxdem run                    # the built-in default scene (a small settle run)
    jaxdem run --size 8 --steps 20000 --precision 32 --out results/
    jaxdem info results/settle.h5
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path


def _run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", args.precision == 64)
    import jax.numpy as jnp
    import numpy as np

    import jaxdem as jd
    from jaxdem import io, plot, scenes

    dtype = jnp.float64 if args.precision == 64 else jnp.float32
    system, state, search = scenes.settle(args.size, dt=args.dt, dtype=dtype, track_energy=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(filename=out / "jaxdem.log", level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    print(f"jaxdem {jd.__version__}: settle scene, N = {state.count} spheres, {args.steps} steps of dt = {args.dt:g} s, float{args.precision}")
    every = max(1, args.steps // args.records)
    n_steps = every * (args.steps // every)
    t0 = time.perf_counter()
    sim = jd.init(system, state, search)
    sim, traj = jd.run(system, sim, n_steps, record_every=every, record=("position", "velocity", "angular_velocity", "energy"), progress=True)
    wall = time.perf_counter() - t0
    ds = io.to_dataset(traj, sim.state, attrs={"scene": "settle", "size": args.size, "dt": args.dt, "steps": n_steps, "precision": args.precision})
    results = io.write(ds, out / "settle.h5")
    speed = np.linalg.norm(np.asarray(sim.state.velocity), axis=1)
    picture = plot.snapshot(sim.state.position, sim.state.radius, speed, out / "settle.png", title=f"settle, N = {state.count}, t = {float(sim.time):.3f} s")
    z = np.asarray(sim.state.position)[:, 2]
    summary = {"N": state.count, "steps": n_steps, "wall_time_s": round(wall, 2), "mean_z_mm": 1e3 * float(z.mean()), "max_z_mm": 1e3 * float(z.max())}
    print(json.dumps(summary))
    print(f"wrote {results} and {picture}")
    return 0


def _info(args) -> int:
    from jaxdem import io

    print(io.open(args.file))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jaxdem", description="Differentiable DEM for geomechanics")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a scene (default: the built-in settle scene)")
    run.add_argument("--size", type=int, default=5, help="lattice size a: N = 2 a^3 spheres (default 5)")
    run.add_argument("--steps", type=int, default=10_000, help="time steps (default 10000)")
    run.add_argument("--dt", type=float, default=1.0e-5, help="time step [s] (default 1e-5)")
    run.add_argument("--records", type=int, default=20, help="number of records (default 20)")
    run.add_argument("--precision", type=int, choices=(32, 64), default=64)
    run.add_argument("--out", default="jaxdem-output", help="output folder (default jaxdem-output)")
    run.set_defaults(func=_run)
    info = sub.add_parser("info", help="describe a results file")
    info.add_argument("file")
    info.set_defaults(func=_info)
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["run"] + list(argv or sys.argv[1:]))
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
