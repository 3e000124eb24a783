"""Notebook (b): twin experiment -- recover E and mu from a drained biaxial curve made with hidden parameters.

2D (disks in a periodic cell; 3D is too slow for 50 iterations on 2 cores):
a specimen is consolidated once, then every evaluation re-consolidates it to
p0 with the trial parameters and shears it (drained: lateral stress held) --
one pure, differentiable rollout (:func:`jaxdem.calibrate.labtest.drained_triaxial_curves`).
The "measured" curves q/p(eps_a) and eps_v(eps_a) come from E = 1e8 Pa,
mu = 0.3; the fit starts a factor 3 off in each (E = 3e8, mu = 0.1) and
uses Levenberg-Marquardt on log E, log mu with exact forward-mode Jacobians
(windowed tangents with W = 100 stalled here: docs/calibration.md).

    python experiments/twin_triaxial.py [--quick] [--window W] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.calibrate import Curve, Parameter, ParameterSpace, calibrate, jacobian_and_residual, objective
from jaxdem.calibrate.labtest import drained_triaxial_curves
from jaxdem.lab import scenes

sys.path.insert(0, str(Path(__file__).resolve().parent))
from kharaz_fit import cost_ratio

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
TRUE = {"E": 1e8, "mu": 0.3}
P0 = 20.0  # N/m (2D, per unit thickness): overlaps ~0.5 % of R at E = 1e8


def specimen(n: int, seed: int = 0):
    """A 2D periodic specimen, consolidated once at the true E (dt chosen for the stiffest E searched: 3 E_true)."""
    system, lab = scenes.periodic_specimen(n=n, dim=2, seed=seed, fraction=0.45, damping=0.2, young=3 * TRUE["E"], friction=TRUE["mu"])
    system = system.replace(materials=system.materials.replace(young=jnp.full((1,), TRUE["E"])))
    lab, _ = scenes.consolidate(system, lab, P0, friction=0.1, max_rate=20.0, record_every=200)
    return system, lab


def make_model(system, lab, n_iso, n_shear, record_every, window, rate):
    def model(theta):
        mats = system.materials.replace(young=jnp.reshape(theta["E"], (1,)), friction=jnp.reshape(theta["mu"], (1, 1)))
        c = drained_triaxial_curves(system.replace(materials=mats), lab, P0, rate, n_iso, n_shear, record_every, window)
        return {"stress_ratio": (c["axial_strain"], c["stress_ratio"]), "volumetric_strain": (c["axial_strain"], c["volumetric_strain"])}

    return model


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced size for CI")
    ap.add_argument("--window", type=int, default=0, help="truncation window W of the tangents (0: exact, the default: see docs/calibration.md)")
    ap.add_argument("--cma", type=int, default=0, help="also run CMA-ES with at most this many simulations (issue item 6)")
    ap.add_argument("--cma-seeds", type=int, default=1, help="CMA-ES runs with seeds 1..n (the median count is compared)")
    ap.add_argument("--cma-population", type=int, default=8, help="CMA-ES population (0: CMA's default, 4 + 3 ln p = 6)")
    ap.add_argument("--target", type=float, default=1e-6, help="loss counted as 'reached' when comparing methods")
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--jacobian-update", choices=["exact", "broyden"], default="broyden",
                    help="Levenberg-Marquardt Jacobians: exact at every accepted point, or Broyden secant updates between exact ones")
    ap.add_argument("--out", default=str(HERE / "results" / "twin"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n, n_iso, n_shear, every, rate = (24, 200, 600, 50, 8.0) if args.quick else (64, 400, 2400, 100, 6.0)
    iterations = min(args.iterations, 5) if args.quick else args.iterations
    t0 = time.perf_counter()
    system, lab = specimen(n)
    t_prep = time.perf_counter() - t0
    window = args.window or None
    model = make_model(system, lab, n_iso, n_shear, every, window, rate)
    # strongly typed like the fit's parameters (a weakly typed Python float would compile the model a second time)
    truth = jax.jit(model)({k: jnp.asarray(v, dtype=jax.dtypes.canonicalize_dtype(float)) for k, v in TRUE.items()})
    curves = [Curve(name, np.asarray(x)[1:], np.asarray(y)[1:]) for name, (x, y) in truth.items()]  # drop eps_a = 0
    space = ParameterSpace([Parameter("E", 3 * TRUE["E"], 1e7, 1e10, log=True), Parameter("mu", TRUE["mu"] / 3, 0.01, 2.0, log=True)])

    t_fwd = t_jac = float("nan")  # --quick (CI) skips the cost measurement and its two extra compilations
    if not args.quick:
        res_fn = jax.jit(objective(model, space, curves)[0])
        jac_fn = jax.jit(jacobian_and_residual(objective(model, space, curves)[0]))  # what calibrate evaluates
        u0 = jnp.asarray(space.initial())
        jax.block_until_ready(res_fn(u0)), jax.block_until_ready(jac_fn(u0))
        t_fwd, t_jac = cost_ratio(jac_fn, res_fn, u0, repeats=7)  # alternated: both timed under the same load

    fit = calibrate(model, space, curves, method="gauss-newton", iterations=iterations, tolerance=1e-12, jacobian_update=args.jacobian_update)
    fit.plot(path=out / "twin_fit.png")
    err = {k: fit.params[k] / TRUE[k] - 1 for k in TRUE}
    summary = {
        "particles": n, "steps": n_iso + n_shear, "window": window, "jacobian_update": args.jacobian_update, "truth": TRUE, "start": {"E": 3 * TRUE["E"], "mu": TRUE["mu"] / 3},
        "params": fit.params, "relative_error": err, "std": fit.std, "loss_history": fit.loss_history.tolist(),
        "iterations": len(fit.loss_history) - 1, "evaluations": fit.evaluations,
        "forward_s": t_fwd, "jacobian_s": t_jac, "jacobian_cost_in_forward_runs": t_jac / t_fwd,
        "simulation_equivalents": fit.evaluations["forward"] + fit.evaluations["jacobian"] * t_jac / t_fwd,
        "wall_time_s": fit.wall_time, "specimen_s": t_prep,
        "params_history": {k: v.tolist() for k, v in fit.params_history.items()},
        "target_loss": args.target,
        "simulations_to_target": fit.simulations_to_reach(args.target, jacobian_cost=t_jac / t_fwd),
    }
    if args.cma:
        from jaxdem.calibrate import cma_es

        runs = [cma_es(model, space, curves, sigma0=0.5, max_evaluations=args.cma, tolerance=args.target, population=args.cma_population or None, seed=seed)
                for seed in range(1, 1 + args.cma_seeds)]
        per_seed = [bb.simulations_to_reach(args.target) for bb in runs]
        bb = runs[int(np.argmin([r.loss for r in runs]))]
        summary["cma_es"] = {"params": bb.params, "loss": bb.loss, "simulations": bb.evaluations["forward"], "wall_time_s": bb.wall_time,
                             "simulations_to_target": float(np.median(per_seed)), "simulations_to_target_per_seed": per_seed,
                             "population": args.cma_population or "CMA default", "seeds": list(range(1, 1 + args.cma_seeds)),
                             "loss_history": bb.loss_history.tolist()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: summary[k] for k in ("params", "relative_error", "iterations", "evaluations", "simulation_equivalents",
                                             "jacobian_cost_in_forward_runs", "wall_time_s", "simulations_to_target")}, indent=2))
    if "cma_es" in summary:
        print(json.dumps({k: v for k, v in summary["cma_es"].items() if k != "loss_history"}, indent=2))
    return summary


if __name__ == "__main__":
    main()
