"""Notebook (a): fit friction mu and restitution e to Kharaz, Gorham & Salman (2001) oblique impacts.

5 mm alumina spheres on glass at 3.9 m/s (data: experiments/data/, with their
citation). The model is one Hertz-Mindlin sphere hitting a rigid plane at each
measured angle, all angles in one ``vmap``-ed rollout; the loss compares the
tangential restitution v_t,out/v_t,in and the rebound spin (both curves
interpolated on their measured angles). Fitted by Levenberg-Marquardt
(forward-mode Jacobian, exact: a single impact is not chaotic) and, for
comparison, by CMA-ES on the same loss (issue item 6).

    python experiments/kharaz_fit.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxdem as jd
from jaxdem.calibrate import Curve, Parameter, ParameterSpace, calibrate, cma_es

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
DATA = HERE / "data" / "kharaz2001_alumina_on_glass.csv"
R, E, NU, RHO, SPEED = 2.5e-3, 380e9, 0.23, 4000.0, 3.9


def best_time(fn, *args, repeats=5) -> float:
    """The fastest of ``repeats`` warm calls [s] (the minimum is the least disturbed by other jobs on a shared machine)."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return min(times)


def cost_ratio(slow, fast, *args, repeats=5) -> tuple[float, float]:
    """(t_fast, t_slow): fastest warm calls of two functions timed alternately, so both see the same machine load."""
    t_slow, t_fast = [], []
    for _ in range(repeats):
        t_fast.append(best_time(fast, *args, repeats=1))
        t_slow.append(best_time(slow, *args, repeats=1))
    return min(t_fast), min(t_slow)


def load():
    rows = [line.split(",") for line in DATA.read_text().splitlines() if line and not line.startswith("#")][1:]
    out = {}
    for q, a, v in rows:
        out.setdefault(q, ([], []))
        out[q][0].append(float(a)), out[q][1].append(float(v))
    return {k: (np.array(a), np.array(v)) for k, (a, v) in out.items()}


def impact_model(angles_deg, dt_fraction=0.01):
    """theta -> {"tangential_cor": (angles, v_t,out/v_t,in), "spin": (angles, omega)} for one sphere on a rigid plane."""
    mats = jd.Materials.create([E, np.inf], NU, RHO, friction=0.1, restitution=0.9)
    walls = jd.Planes.create([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], material=1)
    state = jd.State.create([[0.0, 0.0, R]], R, mats, walls=walls)
    m = float(state.mass[0])
    tc = float(jd.hertz_contact_time(m, R, E / (1 - NU**2), SPEED))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(dt_fraction * tc))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True), check=False)
    n = int(np.ceil(1.3 / dt_fraction))
    angles = jnp.asarray(np.sort(angles_deg))
    rad = jnp.deg2rad(angles)

    def one(mu, e, a):
        v_in = jnp.stack([SPEED * jnp.sin(a), 0.0, -SPEED * jnp.cos(a)])
        s0 = sim.replace(state=sim.state.replace(velocity=v_in[None]))
        pair = lambda t, x: t.at[0, 1].set(x).at[1, 0].set(x)
        mats_t = system.materials.replace(friction=pair(system.materials.friction, mu), restitution=pair(system.materials.restitution, e))
        out = jd.rollout(system.replace(materials=mats_t), s0, n, checkpoint_every=max(1, n // 10)).state
        return out.velocity[0, 0] / v_in[0], -out.angular_velocity[0, 1]  # Kharaz's sign: topspin negative

    def model(theta):
        cor, spin = jax.vmap(lambda a: one(theta["mu"], theta["e"], a))(rad)
        return {"tangential_cor": (angles, cor), "spin": (angles, spin)}

    return model, n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced size for CI (coarser dt, fewer iterations)")
    ap.add_argument("--jacobian-update", choices=["exact", "broyden"], default="exact",
                    help="Levenberg-Marquardt Jacobians: exact at every accepted point, or Broyden secant updates between exact ones")
    ap.add_argument("--cma-seeds", type=int, default=10, help="CMA-ES runs (seeds 1..n); the median is compared")
    ap.add_argument("--out", default=str(HERE / "results" / "kharaz"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = load()
    tcor, spin = data["tangential_COR_vt_out_over_vt_in"], data["rebound_angular_velocity_rad_s"]
    curves = [Curve("tangential_cor", *tcor), Curve("spin", *spin)]
    model, n = impact_model(np.union1d(tcor[0], spin[0]), dt_fraction=0.04 if args.quick else 0.01)
    space = ParameterSpace([Parameter("mu", 0.3, 1e-3, 1.0, log=True), Parameter("e", 0.7, 0.05, 0.999)])

    # cost of one simulation (all angles) and of one Jacobian, in forward-run equivalents (compiled, warm)
    fwd = jax.jit(lambda u: model(space.to_physical(u)))
    from jaxdem.calibrate import jacobian_and_residual, objective

    t_fwd = t_jac = float("nan")  # --quick (CI) skips the cost measurement and its extra compilations
    if not args.quick:
        res_fn = objective(model, space, curves)[0]
        jac = jax.jit(jacobian_and_residual(res_fn))  # what calibrate evaluates at each trial point
        u0 = jnp.asarray(space.initial())
        jax.block_until_ready(fwd(u0)), jax.block_until_ready(jac(u0))
        t_fwd, t_jac = cost_ratio(jac, fwd, u0)

    gn = calibrate(model, space, curves, method="gauss-newton", iterations=5 if args.quick else 30, progress=False, jacobian_update=args.jacobian_update)
    gn.plot(path=out / "kharaz_fit.png")
    sims_gn = gn.evaluations["forward"] + gn.evaluations["jacobian"] * t_jac / t_fwd
    # CMA-ES is stochastic: one run is a sample. It is run from the same start with several seeds and CMA's
    # default population (4 + 3 ln p), and the median number of simulations is what the fit is compared with.
    seeds = range(1, 2 if args.quick else 1 + args.cma_seeds)
    runs = [cma_es(model, space, curves, sigma0=0.5, max_evaluations=48 if args.quick else 3000, tolerance=gn.loss * 1.0001, seed=s)
            for s in seeds]
    # simulations to reach the same loss: within 1 % (and 0.01 %) of the best final loss of all methods
    best = min(gn.loss, *(bb.loss for bb in runs))
    reach = {}
    for tol in (1e-2, 1e-4):
        per_seed = [bb.simulations_to_reach(best * (1 + tol)) for bb in runs]
        reach[f"{tol:g}"] = {"gauss_newton": gn.simulations_to_reach(best * (1 + tol), jacobian_cost=t_jac / t_fwd),
                             "cma_es": float(np.median(per_seed)), "cma_es_per_seed": per_seed}
    bb = runs[int(np.argmin([r.loss for r in runs]))]
    rms = {c.name: float(np.sqrt(np.mean((np.interp(c.x, *gn.prediction[c.name]) - c.y) ** 2))) for c in curves}
    summary = {
        "steps_per_impact": n, "jacobian_update": args.jacobian_update, "params": gn.params, "std": gn.std, "loss": gn.loss, "rms_error": rms,
        "evaluations": gn.evaluations, "jacobian_cost_in_forward_runs": t_jac / t_fwd, "simulation_equivalents": sims_gn,
        "wall_time_s": gn.wall_time, "simulations_to_reach_loss_within": reach,
        "cma_es": {"seeds": list(seeds), "population": "CMA default (6 for two parameters)", "params": bb.params, "loss": bb.loss,
                   "simulations": [r.evaluations["forward"] for r in runs], "wall_time_s": [r.wall_time for r in runs],
                   "reached_same_loss": [bool(r.loss <= gn.loss * 1.0001) for r in runs]},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
