"""``jaxdem`` command line.

    jaxdem run                          # the built-in default scene (a small settle run)
    jaxdem run configs/settle.toml      # a scene config (see docs/configs.md)
    jaxdem run --size 8 --steps 20000 --precision 32 --out results/
    jaxdem info results/run.h5          # what a results file holds, and how far its run got
    jaxdem plot results/run.h5          # a picture of a frame (default: the last)
    jaxdem resume results/run.h5        # continue a killed run from its last checkpoint
    jaxdem resume results/run.h5 --steps 10000   # or extend a finished one

Long runs show a progress bar (steps, simulated time, steps/s, ETA) and log to
``OUT/jaxdem.log``. Results are written chunk by chunk; see :mod:`jaxdem.io`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _overrides(args) -> dict:
    """Command-line flags as config entries (they win over the file)."""
    out: dict = {}
    if args.size is not None:
        out["particles"] = {"kind": "settle", "size": args.size}
    for flag, section, key in (("steps", "time", "steps"), ("dt", "time", "dt"), ("records", "record", "count")):
        value = getattr(args, flag)
        if value is not None:
            out.setdefault(section, {})[key] = value
    if args.precision is not None:
        out["precision"] = args.precision
    if args.out is not None:
        out["output"] = {"dir": args.out}
    return out


#: a flag's key replaces its alternative in the file (--steps the file's duration, --dt its dt_fraction, --records its every)
_ALTERNATIVES = (("steps", "time", "duration"), ("dt", "time", "dt_fraction"), ("records", "record", "every"))


def _without_alternatives(data: dict, args) -> dict:
    """The file's config less the keys a flag replaces (so that ``--dt`` works on a config that gives ``dt_fraction``)."""
    data = dict(data)
    for flag, section, key in _ALTERNATIVES:
        if getattr(args, flag) is not None and isinstance(data.get(section), dict):
            data[section] = {k: v for k, v in data[section].items() if k != key}
    return data


def _merge(base: dict, extra: dict) -> dict:
    merged = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and key != "particles":
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _enable_precision(precision: int) -> None:
    import jax

    jax.config.update("jax_enable_x64", precision == 64)


def _picture(ds, path: Path, frame: int = -1) -> Path | None:
    """Snapshot of one recorded frame, coloured by speed (if velocities were recorded)."""
    import numpy as np

    from jaxdem import plot

    if "position" not in ds:
        return None
    f = ds.isel(time=frame)
    color = np.linalg.norm(f["velocity"].values, axis=-1) if "velocity" in f else None
    return plot.snapshot(f["position"].values, ds["radius"].values, color, path,
                         title=f"{ds.attrs.get('title', '')}, N = {ds.sizes['particle']}, t = {float(f['time']):.4g} s")


def _run(args) -> int:
    import tomllib

    from jaxdem import config

    data: dict = {}
    source = "built-in default scene"
    if args.config:
        source = args.config
        try:
            with open(args.config, "rb") as f:
                data = tomllib.load(f)
        except FileNotFoundError:
            raise SystemExit(f"{args.config}: no such config file") from None
        except tomllib.TOMLDecodeError as exc:
            raise SystemExit(f"{args.config}: not valid TOML: {exc}") from None
    try:
        cfg = config.validate(_merge(_without_alternatives(data, args), _overrides(args)), source)
    except config.ConfigError as exc:
        raise SystemExit(str(exc)) from None
    _enable_precision(cfg.precision)
    import numpy as np

    import jaxdem as jd
    from jaxdem import io, job

    t0 = time.perf_counter()
    try:
        sim, path = job.run(cfg, progress=not args.quiet)
    except (config.ConfigError, ValueError) as exc:  # bad input the schema cannot see (named by the API): a message, not a traceback
        raise SystemExit(f"{args.config or 'default scene'}: {exc}") from None
    wall = time.perf_counter() - t0
    if cfg.lab is not None:
        return _lab_summary(cfg, sim, path, wall)
    ds = io.open(path)
    picture = _picture(ds, path.with_suffix(".png")) if cfg.output.picture else None
    height = np.asarray(sim.state.position)[:, -1]
    summary = {"title": cfg.title, "N": int(sim.state.count), "steps": int(sim.step), "simulated_time_s": float(sim.time),
               "wall_time_s": round(wall, 2), "mean_height_mm": 1e3 * float(height.mean()), "max_height_mm": 1e3 * float(height.max())}
    print(f"jaxdem {jd.__version__}: " + json.dumps(summary))
    print(f"wrote {path}" + (f" and {picture}" if picture else ""))
    return 0


def _lab_summary(cfg, sim, path, wall) -> int:
    import xarray as xr

    import jaxdem as jd
    from jaxdem import plot

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        ds = ds.load()
    axial = ds["shear_strain"] if ds.attrs.get("test") == "simple_shear" else ds["axial_strain"]
    picture = None
    if cfg.output.picture:
        picture = plot.stress_strain(axial.values, {"q/p": ds["stress_ratio"].values}, volumetric=ds["volumetric_strain"].values,
                                     path=path.with_suffix(".png"), xlabel=f"{axial.name.replace('_', ' ')} [-]",
                                     title=f"{cfg.title}: {ds.attrs.get('test', '')}")
    summary = {"title": cfg.title, "N": int(sim.state.count), "steps": int(sim.step), "wall_time_s": round(wall, 2),
               "p_Pa": float(ds["p"][-1]), "q_over_p": float(ds["stress_ratio"][-1]), "void_ratio": float(ds["void_ratio"][-1])}
    print(f"jaxdem {jd.__version__}: " + json.dumps(summary))
    print(f"wrote {path}" + (f" and {picture}" if picture else ""))
    return 0


def _info(args) -> int:
    from jaxdem import io

    with io.open(args.file) as ds:
        print(ds)
        planned = ds.attrs.get("planned_steps")
    try:
        ckpt = io.read_checkpoint(args.file)
        print(f"\ncheckpoint at step {ckpt['step']} of {planned if planned is not None else '?'} planned; "
              f"{ckpt['records']} records")
    except (ValueError, OSError, KeyError):
        print("\nno checkpoint (this file was not written as a run went)")
    return 0


def _plot(args) -> int:
    from jaxdem import io

    ds = io.open(args.file)
    out = Path(args.out) if args.out else Path(args.file).with_suffix(".png")
    picture = _picture(ds, out, args.frame)
    if picture is None:
        raise SystemExit(f"{args.file}: no recorded positions to plot")
    print(f"wrote {picture}")
    return 0


def _resume(args) -> int:
    from jaxdem import config, io, job

    try:
        stored = io.stored_config(args.file)
    except FileNotFoundError:
        raise SystemExit(f"{args.file}: no such results file") from None
    if stored is None:
        raise SystemExit(f"{args.file}: not written by 'jaxdem run' (no stored config)")
    _enable_precision(stored.get("precision", 64))
    try:
        sim, path = job.resume(args.file, extra_steps=args.steps or 0, progress=not args.quiet)
    except (ValueError, config.ConfigError) as exc:
        raise SystemExit(str(exc)) from None
    print(f"resumed {path}: now at step {int(sim.step)}, t = {float(sim.time):.6g} s")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jaxdem", description="Differentiable DEM for geomechanics")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a scene config (default: the built-in settle scene)")
    run.add_argument("config", nargs="?", help="a scene config (TOML, see configs/ and docs/configs.md)")
    run.add_argument("--size", type=int, help="settle scene: lattice size a, N = 2 a^3 spheres (default 5)")
    run.add_argument("--steps", type=int, help="time steps (overrides time.steps)")
    run.add_argument("--dt", type=float, help="time step [s] (overrides time.dt)")
    run.add_argument("--records", type=int, help="number of records (overrides record.count)")
    run.add_argument("--precision", type=int, choices=(32, 64))
    run.add_argument("--out", help="output folder (overrides output.dir; default jaxdem-output)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_run)
    info = sub.add_parser("info", help="describe a results file")
    info.add_argument("file")
    info.set_defaults(func=_info)
    plot = sub.add_parser("plot", help="picture of a recorded frame")
    plot.add_argument("file")
    plot.add_argument("--frame", type=int, default=-1, help="record index (default: the last)")
    plot.add_argument("--out", help="PNG path (default: next to the file)")
    plot.set_defaults(func=_plot)
    resume = sub.add_parser("resume", help="continue a run from its results file's last checkpoint")
    resume.add_argument("file")
    resume.add_argument("--steps", type=int, help="run this many steps beyond the planned end")
    resume.add_argument("--quiet", action="store_true", help="no progress bar")
    resume.set_defaults(func=_resume)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv if argv else ["run"])
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
