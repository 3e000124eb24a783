"""Drained triaxial compression of a dense and a loose random periodic packing (3D).

    python -m experiments.triaxial [--n 2000] [--strain 0.2] [--pressure 1e5]

One random gas (seed 0, solid fraction 0.3: the gas of
experiments/yade_periodic.py) is consolidated isotropically to p0 twice by
:func:`jaxdem.specimen.compact.compact_periodic` (cell strain <= 1e-5 per step,
local damping 0.2, dt = 0.15 t_R): with frictionless contacts (dense
specimen) and with mu = 0.5 (loose specimen);
both are then sheared with mu = 0.5 at a constant axial strain rate while
the lateral stresses are held at p0 by the servo. Results: one netCDF file
per specimen in experiments/results/, a summary JSON, and docs/triaxial.png
(q/p and volumetric strain against axial strain).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

from jaxdem.lab import scenes
from jaxdem.specimen import compact

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"

#: material: E/p0 = 1e4 (with E/p0 = 1e3 the grains are so soft -- overlaps ~2 % of R -- that a dense
#: 150-sphere specimen did not dilate; at 1e4 it peaks and dilates, as measured while writing this script)
SHEAR_FRICTION = 0.5
PREPARATION = {"dense": 0.0, "loose": SHEAR_FRICTION}


def run(n: int, axial_strain: float, pressure: float, strain_per_step: float, record_every: int, young: float) -> dict:
    from experiments.yade_periodic import COMPACTION_STRAIN_PER_STEP, gas, jaxdem_scene

    out = {}
    position, radii, side = gas(n)  # the gas of the YADE comparison (solid fraction 0.3, R = 1 mm +- 20 %)
    for name, prep_friction in PREPARATION.items():
        t0 = time.perf_counter()
        print(f"{name}: consolidating", flush=True)
        system, state = jaxdem_scene(position, radii, side, young=young)
        res = compact.compact_periodic(system, state, pressure, friction=prep_friction, strain_per_step=COMPACTION_STRAIN_PER_STEP,
                                       record_every=record_every, max_steps=2_000_000)
        t1 = time.perf_counter()
        print(f"{name}: consolidated in {t1 - t0:.0f} s ({res.steps} steps, e = {res.void_ratio:.3f}); shearing", flush=True)
        rate = strain_per_step / float(system.dt)
        lab, ds = scenes.drained_triaxial(system, res.lab, rate, axial_strain, confining=pressure, record_every=record_every)
        t2 = time.perf_counter()
        ds.attrs.update(specimen=name, preparation_friction=prep_friction, shear_friction=SHEAR_FRICTION, n=n, young=young)
        RESULTS.mkdir(parents=True, exist_ok=True)
        ds.to_netcdf(RESULTS / f"triaxial_{name}.nc", engine="h5netcdf")
        lateral = np.stack([ds.stress.values[:, i, i] for i in range(2)], 1)
        out[name] = {
            "initial_void_ratio": float(ds.void_ratio[0]),
            "peak_stress_ratio": float(ds.stress_ratio.max()),
            "axial_strain_at_peak": float(ds.axial_strain[int(ds.stress_ratio.argmax())]),
            "final_stress_ratio": float(ds.stress_ratio[-1]),
            "final_volumetric_strain": float(ds.volumetric_strain[-1]),
            "min_volumetric_strain": float(ds.volumetric_strain.min()),
            "max_lateral_stress_error": float(np.max(np.abs(lateral[1:] / pressure - 1))),
            "max_inertial_number": float(ds.inertial_number[1:].max()),
            "mean_unbalanced_force_ratio": float(ds.unbalanced_force_ratio[1:].mean()),
            "consolidation_s": t1 - t0,
            "shear_s": t2 - t1,
            "shear_steps": len(ds.time) * record_every,
            "dt": float(system.dt),
        }
        print(name, out[name], flush=True)
    return out


def plot(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import xarray as xr

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for name, style in (("dense", "-"), ("loose", "--")):
        ds = xr.open_dataset(RESULTS / f"triaxial_{name}.nc", engine="h5netcdf")
        a.plot(100 * ds.axial_strain, ds.stress_ratio, style, label=f"{name} (e0 = {float(ds.void_ratio[0]):.3f})")
        b.plot(100 * ds.axial_strain, 100 * ds.volumetric_strain, style, label=name)
    a.set(xlabel="axial strain [%]", ylabel="q / p", title="drained triaxial, periodic cell")
    b.set(xlabel="axial strain [%]", ylabel="volumetric strain [%] (compression +)")
    b.axhline(0, color="0.7", lw=0.8)
    a.legend(), b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--strain", type=float, default=0.2)
    ap.add_argument("--pressure", type=float, default=1e5)
    ap.add_argument("--strain-per-step", type=float, default=2e-5)
    ap.add_argument("--record-every", type=int, default=500)
    ap.add_argument("--young", type=float, default=1e9)
    args = ap.parse_args()
    summary = run(args.n, args.strain, args.pressure, args.strain_per_step, args.record_every, args.young)
    summary["machine"] = f"{platform.node()} {platform.processor() or platform.machine()}, jax {jax.__version__}, float64, CPU"
    summary["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    summary["args"] = vars(args)
    (RESULTS / "triaxial.json").write_text(json.dumps(summary, indent=2))
    plot(ROOT / "docs" / "triaxial.png")


if __name__ == "__main__":
    main()
