"""Which gradients point the right way on a dense, quasi-static rollout? (issue item 2)

Scene: 2D periodic specimens of disks consolidated to p0 (notebook (b)'s),
then compressed oedometrically (axial strain rate, lateral strains zero)
for up to ``n_max`` steps. Output y_L = ln <sigma_yy> over the first L steps' records.
In the quasi-static limit a strain-controlled test of Hertz-Mindlin grains
scales exactly with E (at fixed strain every overlap is fixed by the
kinematics and every force law is proportional to E*, G* or mu F_n), so
d y_L / d ln E -> 1: a closed-form reference besides finite differences.

For each remedy, the derivative d y_L / d ln E by forward mode (the same
truncation as reverse mode: tests/test_calibrate_grad.py) against the
central difference at h = 0.02 in ln E, both averaged over the specimen
realisations (ensemble FD). Remedies: plain (exact) tangents, windowed
truncation W = 25, 100, 400 steps, heavy damping (local damping 0.7 instead
of 0.2), realisation averaging (the ensemble means themselves; the table
also gives the spread over realisations).

    python experiments/gradient_remedies.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.calibrate.labtest import lab_rollout
from jaxdem.lab import scenes
from jaxdem.lab.control import Stage, start

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent


def main(argv=None):
    import sys

    sys.path.insert(0, str(HERE))
    from twin_triaxial import P0

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results" / "remedies"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n, n_max, every, seeds, rate = (16, 200, 25, [0], 8.0) if args.quick else (64, 3200, 25, [0, 1, 2], 8.0)
    lengths = [n_max // 8, n_max // 4, n_max // 2, n_max]
    configs = {"plain": (None, 0.2), "W=25": (25, 0.2), "W=100": (100, 0.2), "W=400": (400, 0.2), "damped 0.7": (None, 0.7),
               "damped 0.7, W=100": (100, 0.7)}
    if args.quick:
        configs = {"plain": (None, 0.2), "W=25": (25, 0.2)}
    stage = Stage.create([False, False], [0.0, -rate], max_rate=rate)
    t0 = time.perf_counter()
    table = {name: {"grad": [], "fd": []} for name in configs}
    for seed in seeds:
        system, lab = scenes.periodic_specimen(n=n, dim=2, seed=seed, fraction=0.45, damping=0.2, young=3e8, friction=0.3)
        system = system.replace(materials=system.materials.replace(young=jnp.full((1,), 1e8)))
        lab, _ = scenes.consolidate(system, lab, P0, friction=0.1, max_rate=20.0, record_every=200)

        def outputs(log_e, window, damping, system=system, lab=lab):
            s = system.replace(materials=system.materials.replace(young=jnp.exp(log_e)[None]), damping=system.damping.replace(coefficient=damping))
            _, rec = lab_rollout(s, start(s, lab.sim), [(stage, n_max)], every, window)
            syy = rec["stress"][:, 1, 1]
            return jnp.stack([jnp.log(jnp.mean(syy[: L // every])) for L in lengths])

        fwd = jax.jit(outputs, static_argnums=1)
        tangent = jax.jit(lambda x, w, d: jax.jvp(lambda y: outputs(y, w, d), (x,), (1.0,))[1], static_argnums=1)
        x0, h = jnp.log(1e8), 0.02
        for name, (window, damping) in configs.items():
            table[name]["grad"].append(np.asarray(tangent(x0, window, damping)))
            table[name]["fd"].append((np.asarray(fwd(x0 + h, None, damping)) - np.asarray(fwd(x0 - h, None, damping))) / (2 * h))
    rows = {}
    for name, v in table.items():
        g, f = np.array(v["grad"]), np.array(v["fd"])
        rows[name] = {"steps": lengths, "grad_mean": g.mean(0).tolist(), "grad_spread": g.std(0).tolist(), "max_abs_grad": np.abs(g).max(0).tolist(),
                      "fd_mean": f.mean(0).tolist(), "relative_error_vs_ensemble_fd": (np.abs(g.mean(0) - f.mean(0)) / np.abs(f.mean(0))).tolist()}
    summary = {"particles": n, "realisations": len(seeds), "record_every": every, "axial_rate": rate, "fd_step_lnE": 0.02,
               "machine": f"{platform.machine()} {platform.processor() or ''} {jax.device_count()} device(s), {platform.node()}",
               "date": time.strftime("%Y-%m-%d"), "wall_s": time.perf_counter() - t0, "results": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, r in rows.items():
        ax[0].semilogy(r["steps"], np.maximum(r["max_abs_grad"], 1e-16), "o-", label=name)
        ax[1].semilogy(r["steps"], np.maximum(r["relative_error_vs_ensemble_fd"], 1e-16), "o-", label=name)
    ax[0].set(xlabel="rollout length [steps]", ylabel="max |d ln<sigma> / d ln E| over realisations")
    ax[1].set(xlabel="rollout length [steps]", ylabel="|grad - ensemble FD| / |ensemble FD|")
    ax[0].axhline(1.0, color="k", lw=0.5)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "gradient_remedies.png", dpi=120)
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
