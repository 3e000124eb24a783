"""jaxdem against YADE's periodic cell controller on the same packing and parameters.

    apt-get install -y yade
    python experiments/yade_periodic.py compaction --n 10000   # specimen issue: dense specimen at a target stress
    python experiments/yade_periodic.py triaxial --n 4000      # lab issue: drained triaxial to 20 % axial strain

Both codes start from the same random gas (jaxdem.specimen.random_packing in a
periodic cube at solid fraction 0.3, radii uniform in R (1 +- 0.2), R = 1 mm,
seed 0), with the same Hertz-Mindlin contact (E = 1 GPa, nu = 0.3,
rho = 2650 kg/m^3, restitution 0.5 normal and tangential), the same time step
(0.15 of the Rayleigh step of the smallest sphere), Cundall local damping 0.2
and the same servo limits:

* **compaction**: isotropic compression with frictionless contacts (a dense
  specimen) to p0 = 100 kPa, the cell strain rate capped at 1e-5 per step,
  until every normal stress is within 1 % of p0 and the unbalanced-force ratio
  is below 0.01 -- YADE: ``PeriTriaxController(stressMask=7, dynCell=True,
  maxUnbalanced=0.01, relStressTol=0.01)``; jaxdem:
  :func:`jaxdem.specimen.compact.compact_periodic`;
* **triaxial**: the compacted specimen, friction set to 0.5, axial
  compression at 2e-5 strain per step to 20 % axial strain while the lateral
  stresses are held at p0 -- YADE: the same controller with ``stressMask=3``
  (its example ``periodic-triax.py``); jaxdem:
  :func:`jaxdem.lab.scenes.drained_triaxial`.

YADE runs single-threaded (``-j1``), one code after the other on the same
machine. Wall times exclude start-up; jaxdem's include its compilation (timed
separately where possible). Results: experiments/results/yade_periodic.jsonl,
docs/yade_triaxial.png, and the section between the markers in
docs/performance.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np

import jaxdem as jd
from jaxdem.lab import scenes
from jaxdem.specimen import Uniform, compact
from jaxdem.specimen import generate as gen

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results" / "yade_periodic.jsonl"
MATERIAL = {"young": 1e9, "poisson": 0.3, "density": 2650.0, "friction": 0.5, "restitution": 0.5}
RADIUS, SPREAD, FRACTION, PRESSURE, DAMPING, DT_FRACTION = 1e-3, 0.2, 0.3, 1e5, 0.2, 0.15
COMPACTION_STRAIN_PER_STEP, SHEAR_STRAIN_PER_STEP, AXIAL_STRAIN = 1e-5, 2e-5, 0.2
RECORD_EVERY = 500

YADE_SCRIPT = r'''
import json, math, time
p = json.load(open(PARAMS))
data = json.load(open(p["gas"]))
O.periodic = True
O.cell.setBox(*([data["side"]] * 3))
mat = O.materials.append(FrictMat(young=p["young"], poisson=p["poisson"], density=p["density"], frictionAngle=0.0))
for x, r in zip(data["position"], data["radius"]):
    O.bodies.append(sphere(x, r, material=mat))
dt, pressure, records = p["dt"], p["pressure"], []
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb()], verletDist=0.1 * p["radius"]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom()],
                    [Ip2_FrictMat_FrictMat_MindlinPhys(en=MatchMaker(algo="val", val=p["restitution"]),
                                                       es=MatchMaker(algo="val", val=p["restitution"]))],
                    [Law2_ScGeom_MindlinPhys_Mindlin()]),
    PeriTriaxController(label="triax", goal=(-pressure,) * 3, stressMask=7, dynCell=True,
                        maxStrainRate=(p["compaction_rate"],) * 3, maxUnbalanced=0.01, relStressTol=0.01,
                        doneHook="compacted()"),
    NewtonIntegrator(damping=p["damping"]),
    PyRunner(command="record()", iterPeriod=p["record_every"]),
]
O.dt = dt
phase = ["compaction"]
v0 = [O.cell.volume]

def record():
    s = triax.stress
    records.append({"phase": phase[0], "iter": O.iter, "stress": [-s[0], -s[1], -s[2]], "strain": [-triax.strain[i] for i in range(3)],
                    "volume": O.cell.volume, "porosity": porosity(), "unbalanced": unbalancedForce(),
                    "coordination": 2.0 * sum(1 for i in O.interactions if i.isReal) / len(O.bodies)})
    if O.iter > p["max_iter"]:
        O.pause()

def compacted():
    O.pause()

def sheared():
    O.pause()

t0 = time.time()
O.run(); O.wait()
t_compaction = time.time() - t0
record()
out = {"compaction_seconds": t_compaction, "compaction_steps": O.iter, "records": records}
if p["mode"] == "triaxial":
    phase[0] = "triaxial"
    v0[0] = O.cell.volume
    start = O.iter
    O.cell.trsf = Matrix3.Identity
    mat_f = math.atan(p["friction"])
    for b in O.bodies:
        b.mat.frictionAngle = mat_f
    for i in O.interactions:
        if i.isReal:
            i.phys.tangensOfFrictionAngle = p["friction"]
    triax.goal = (-pressure, -pressure, -p["axial_strain"])
    triax.stressMask = 3
    triax.maxStrainRate = (10 * p["shear_rate"], 10 * p["shear_rate"], p["shear_rate"])
    triax.maxUnbalanced = 10
    triax.doneHook = "sheared()"
    t0 = time.time()
    O.run(); O.wait()
    record()
    out.update(triaxial_seconds=time.time() - t0, triaxial_steps=O.iter - start, v0=v0[0])
json.dump(out, open(p["out"], "w"))
'''


def gas(n: int, seed: int = 0):
    radii = np.asarray(Uniform(RADIUS * (1 - SPREAD), RADIUS * (1 + SPREAD)).sample(jax.random.key(seed), n))
    side = (gen.solid_volume(radii, 3) / FRACTION) ** (1 / 3)
    position = gen.random_packing(jax.random.key(seed + 1), radii, gen.Box((0.0,) * 3, (side,) * 3, periodic=True))
    return position, radii, side


def time_step(radii, young: float = MATERIAL["young"]) -> float:
    return DT_FRACTION * float(jd.rayleigh_step(float(np.min(radii)), MATERIAL["density"], young, MATERIAL["poisson"]))


def run_yade(mode: str, position, radii, side, work: Path) -> dict:
    dt = time_step(radii)
    (work / "gas.json").write_text(json.dumps({"position": position.tolist(), "radius": radii.tolist(), "side": side}))
    params = {"gas": str(work / "gas.json"), "out": str(work / "yade_out.json"), "mode": mode, "dt": dt, "pressure": PRESSURE,
              "radius": RADIUS, "damping": DAMPING, "record_every": RECORD_EVERY, "max_iter": 3_000_000,
              "compaction_rate": COMPACTION_STRAIN_PER_STEP / dt, "shear_rate": SHEAR_STRAIN_PER_STEP / dt,
              "axial_strain": AXIAL_STRAIN, **MATERIAL}
    (work / "params.json").write_text(json.dumps(params))
    script = work / "yade_periodic.py"
    script.write_text(f"PARAMS = {str(work / 'params.json')!r}\n" + YADE_SCRIPT)
    subprocess.run(["yade", "-n", "-x", "-j1", str(script)], check=True, cwd=work, stdout=subprocess.DEVNULL,
                   env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads((work / "yade_out.json").read_text())


def jaxdem_scene(position, radii, side, young: float = MATERIAL["young"]):
    """The gas as a jaxdem periodic scene: ``(system, state)`` (Hertz-Mindlin, local damping, dt = 0.15 t_R)."""
    mats = jd.Materials.create(young, MATERIAL["poisson"], MATERIAL["density"], friction=MATERIAL["friction"],
                               restitution=MATERIAL["restitution"])
    state = jd.State.create(position, radii, mats, cell=jd.Cell.create([side] * 3))
    system = jd.System(model=jd.ContactModel(jd.Hertz(), jd.Mindlin()), materials=mats, dt=jnp.asarray(time_step(radii, young)),
                       damping=jd.LocalDamping(DAMPING))
    return system, state


def run_jaxdem(mode: str, position, radii, side) -> dict:
    system, state = jaxdem_scene(position, radii, side)
    t0 = time.perf_counter()
    res = compact.compact_periodic(system, state, PRESSURE, friction=0.0, damping=DAMPING, strain_per_step=COMPACTION_STRAIN_PER_STEP,
                                   record_every=RECORD_EVERY, max_steps=3_000_000)
    out = {"compaction_seconds": time.perf_counter() - t0, "compaction_steps": res.steps, "porosity": res.porosity,
           "stress": np.diagonal(res.stress).tolist(), "coordination": res.coordination, "unbalanced": res.unbalanced_force_ratio}
    if mode == "triaxial":
        t0 = time.perf_counter()
        rate = SHEAR_STRAIN_PER_STEP / float(system.dt)
        _, ds = scenes.drained_triaxial(system, res.lab, rate, AXIAL_STRAIN, confining=PRESSURE, record_every=RECORD_EVERY)
        out.update(triaxial_seconds=time.perf_counter() - t0, triaxial_steps=int(round(AXIAL_STRAIN / SHEAR_STRAIN_PER_STEP)),
                   curve={k: ds[k].values.tolist() for k in ("axial_strain", "volumetric_strain", "stress_ratio", "p", "q", "void_ratio")})
    return out


def yade_summary(mode: str, y: dict) -> dict:
    comp = [r for r in y["records"] if r["phase"] == "compaction"][-1]
    out = {"compaction_seconds": y["compaction_seconds"], "compaction_steps": y["compaction_steps"], "porosity": comp["porosity"],
           "stress": comp["stress"], "coordination": comp["coordination"], "unbalanced": comp["unbalanced"]}
    if mode == "triaxial":
        tri = [r for r in y["records"] if r["phase"] == "triaxial"]
        s = np.array([r["stress"] for r in tri])
        p, q = s.mean(1), s[:, 2] - 0.5 * (s[:, 0] + s[:, 1])
        n = np.array([r["porosity"] for r in tri])
        out.update(triaxial_seconds=y["triaxial_seconds"], triaxial_steps=y["triaxial_steps"],
                   curve={"axial_strain": [r["strain"][2] for r in tri], "volumetric_strain": [1 - r["volume"] / y["v0"] for r in tri],
                          "stress_ratio": (q / p).tolist(), "p": p.tolist(), "q": q.tolist(), "void_ratio": (n / (1 - n)).tolist()})
    return out


def plot(rows: list[dict], path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    for k, r in enumerate(rows):
        c = r["curve"]
        label = f"{r['code']} (N = {r['n']:,})"
        a.plot(np.asarray(c["axial_strain"]) * 100, c["stress_ratio"], color=f"C{k}", label=label)
        b.plot(np.asarray(c["axial_strain"]) * 100, np.asarray(c["volumetric_strain"]) * 100, color=f"C{k}", label=label)
    a.set(xlabel="axial strain [%]", ylabel="q / p", title="drained triaxial, dense periodic specimen")
    b.set(xlabel="axial strain [%]", ylabel="volumetric strain [%] (compression +)", title="volume change")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path)


def report():
    """Rewrite the YADE section of docs/performance.md from the latest rows of each mode."""
    rows = [json.loads(line) for line in RESULTS.read_text().splitlines() if line.strip()]
    latest = {}
    for r in rows:
        latest[(r["mode"], r["code"])] = r
    lines = ["<!-- yade-periodic:begin -->", "## Periodic cell against YADE (`python experiments/yade_periodic.py`)", "",
             "Same packing, contact law (Hertz-Mindlin, E = 1 GPa, e = 0.5), dt (0.15 t_R), local damping 0.2 and servo limits in both "
             "codes; YADE 2023.02a (Debian, `-j1`), jaxdem on the CPU (2 cores). Compaction: frictionless isotropic compression of a "
             "gas at solid fraction 0.3 to p0 = 100 kPa (all axes within 1 %, unbalanced-force ratio < 0.01). Triaxial: that specimen, "
             "mu = 0.5, 2e-5 axial strain per step to 20 %, lateral stresses held at p0.", "",
             "| test | code | N | date | machine | steps | wall time [s] | particle-steps/s | porosity after compaction | Z | peak q/p | q/p at the end | vol. strain at the end |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (mode, code), r in sorted(latest.items()):
        steps = r["compaction_steps"] + r.get("triaxial_steps", 0)
        seconds = r["compaction_seconds"] + r.get("triaxial_seconds", 0.0)
        c = r.get("curve")
        tail = (f"{max(c['stress_ratio']):.3f} | {c['stress_ratio'][-1]:.3f} | {100 * c['volumetric_strain'][-1]:.2f} %" if c else "— | — | —")
        lines.append(f"| {mode} | {code} | {r['n']:,} | {r['date']} | {r['machine']} | {steps:,} | {seconds:.0f} | "
                     f"{r['n'] * steps / seconds:.2e} | {r['porosity']:.4f} | {r['coordination']:.2f} | {tail} |")
    tri = [r for (mode, _), r in sorted(latest.items()) if mode == "triaxial"]
    if tri:
        plot(tri, ROOT / "docs" / "yade_triaxial.png")
        lines += ["", "![jaxdem and YADE drained triaxial](yade_triaxial.png)"]
    lines += ["", "<!-- yade-periodic:end -->"]
    doc = ROOT / "docs" / "performance.md"
    text = doc.read_text()
    begin, end = "<!-- yade-periodic:begin -->", "<!-- yade-periodic:end -->"
    section = "\n".join(lines)
    if begin in text:
        text = text[: text.index(begin)] + section + text[text.index(end) + len(end):]
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    doc.write_text(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["compaction", "triaxial", "report"])
    ap.add_argument("--n", type=int, default=None, help="spheres (default 10,000 for compaction, 4,000 for triaxial)")
    ap.add_argument("--codes", nargs="+", default=["yade", "jaxdem"])
    args = ap.parse_args(argv)
    if args.mode != "report":
        n = args.n or (10_000 if args.mode == "compaction" else 4_000)
        position, radii, side = gas(n)
        cores = len(os.sched_getaffinity(0))  # a run pinned with `taskset -c 0` reports 1 of 2 cores
        machine = f"{platform.machine()}, {cores} of {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start"
        for code in args.codes:
            print(f"{args.mode}: {code}, N = {n}", flush=True)
            if code == "yade":
                with tempfile.TemporaryDirectory() as work:
                    row = yade_summary(args.mode, run_yade(args.mode, position, radii, side, Path(work)))
            else:
                row = run_jaxdem(args.mode, position, radii, side)
            row.update(mode=args.mode, code=code if code == "jaxdem" else "YADE 2023.02a", n=n,
                       date=datetime.date.today().isoformat(), machine=machine)
            print({k: v for k, v in row.items() if k != "curve"}, flush=True)
            RESULTS.parent.mkdir(parents=True, exist_ok=True)
            with open(RESULTS, "a") as f:
                f.write(json.dumps(row) + "\n")
    report()


if __name__ == "__main__":
    main()
