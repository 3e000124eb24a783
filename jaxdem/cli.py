"""``jaxdem`` command line.

    jaxdem run                    # the built-in default scene (a small settle run)
    jaxdem run configs/settle.toml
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


#: keys of a run config (TOML) and their types; CLI flags override the file
CONFIG_KEYS = {"scene": str, "size": int, "steps": int, "dt": float, "records": int, "precision": int, "out": str}
DEFAULTS = {"scene": "settle", "size": 5, "steps": 10_000, "dt": 1.0e-5, "records": 20, "precision": 64, "out": "jaxdem-output"}


def load_config(path) -> dict:
    """Read a run config, naming any unknown key or wrong type."""
    import tomllib

    with open(path, "rb") as f:
        cfg = tomllib.load(f)
    for key, value in cfg.items():
        if key not in CONFIG_KEYS:
            raise SystemExit(f"{path}: unknown key '{key}'; allowed: {', '.join(CONFIG_KEYS)}")
        kind = CONFIG_KEYS[key]
        if not isinstance(value, kind) or isinstance(value, bool) or (kind is float and not isinstance(value, (int, float))):
            raise SystemExit(f"{path}: '{key}' must be {kind.__name__}; got {value!r}")
    if cfg.get("scene", "settle") != "settle":
        raise SystemExit(f"{path}: scene must be 'settle' (the only built-in scene so far); got {cfg['scene']!r}")
    if cfg.get("precision", 64) not in (32, 64):
        raise SystemExit(f"{path}: precision must be 32 or 64; got {cfg['precision']!r}")
    return cfg


def _run(args) -> int:
    cfg = dict(DEFAULTS)
    if args.config:
        cfg.update(load_config(args.config))
    for key in CONFIG_KEYS:
        if getattr(args, key, None) is not None:
            cfg[key] = getattr(args, key)
    args = argparse.Namespace(**cfg)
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
    run.add_argument("config", nargs="?", help="a run config (TOML, see configs/settle.toml); default: the built-in scene")
    run.add_argument("--size", type=int, help="lattice size a: N = 2 a^3 spheres (default 5)")
    run.add_argument("--steps", type=int, help="time steps (default 10000)")
    run.add_argument("--dt", type=float, help="time step [s] (default 1e-5)")
    run.add_argument("--records", type=int, help="number of records (default 20)")
    run.add_argument("--precision", type=int, choices=(32, 64))
    run.add_argument("--out", help="output folder (default jaxdem-output)")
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
