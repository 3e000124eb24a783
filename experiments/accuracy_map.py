"""Speed-accuracy map, oblique impacts and neighbour skin (optimisation issue, item 3).

    python experiments/accuracy_map.py              # both parts; writes docs/accuracy.md sections and PNGs
    python experiments/accuracy_map.py oblique      # one part
    python experiments/accuracy_map.py skin
    python experiments/accuracy_map.py settle

**Oblique impacts.** An alumina sphere (Kharaz, Gorham & Salman 2001: R =
2.5 mm, E = 380 GPa, nu = 0.23, rho = 4000 kg/m^3, 3.9 m/s) hits a rigid
plane with Hertz + Mindlin (mu = 0.1, e = 0.9) at 5 deg (sticking: the
tangential spring reverses the surface velocity), 20 deg (the transition,
where the outcome is most sensitive) and 60 deg (gross sliding). Measured:
normal and tangential restitution and the rebound spin omega R / v_t,in,
against a float64 reference at dt = t_c/2000, for dt/t_c from 0.2 to 0.005 in
float64 and float32; the cost is the number of steps per impact (1.3 t_c / dt)
and the wall time per step. ``jaxdem.stable_step``'s limit dt_crit is given
as well: dt/dt_crit is what a user sets.

**Settle statistics.** The settle scene (N = 1,024) to the same physical
time (0.2 s, the benchmark's 20,000 steps of 1e-5 s) with dt from 0.08 to 0.9
of ``jaxdem.stable_step`` (the benchmark's dt is 0.16 of it), float64 and
float32: mean and max height, coordination and kinetic energy against the
finest float64 run. The flow is chaotic, so any two runs differ by the
statistical spread of the packing (the peers differ from each other by ~0.3 %
in mean height and ~1 % in coordination, shared/BENCHMARKS.md); a dt error
shows only where it exceeds that spread.

**Skin.** The settle scene (shared/BENCHMARKS.md, N = 1,024, float64) for the
first 3,000 steps of its fall (the rebuild-heavy phase) with the Verlet skin
from 0.05 R to 0.8 R: the slots per particle K, the wall time
per step, and the largest position difference against skin = 0.2 R (the
benchmark's). A correct list makes the skin a pure cost knob: the answer may
differ only by round-off (the summation order of a row changes with K),
amplified by the chaos of a granular flow.
"""

from __future__ import annotations

import datetime
import json
import platform
import re
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxdem as jd  # noqa: E402
from jaxdem import scenes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "accuracy.md"
RESULTS = ROOT / "experiments" / "results" / "accuracy_map.json"
R, E, NU, RHO, SPEED, MU, COR = 2.5e-3, 380e9, 0.23, 4000.0, 3.9, 0.1, 0.9
ANGLES = (5.0, 20.0, 60.0)
FRACTIONS = (0.2, 0.1, 0.05, 0.02, 0.01, 0.005)
REFERENCE_FRACTION = 0.0005
SKINS = (0.05, 0.1, 0.2, 0.4, 0.8)
SETTLE_FRACTIONS = (0.08, 0.16, 0.32, 0.64, 0.9)  # of stable_step (the sticking Mindlin spring's limit since 2026-12-24)
SETTLE_TIME = 0.2


def _cast(tree, dtype):
    return jax.tree.map(lambda a: a.astype(dtype) if isinstance(a, jax.Array) and jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def oblique_scene(angle_deg: float, fraction: float, dtype=jnp.float64):
    """One sphere about to hit the plane z = 0 at ``angle_deg`` from the normal; dt = fraction t_c."""
    mats = jd.Materials.create([E, np.inf], NU, RHO, friction=MU, restitution=COR)
    walls = jd.Planes.create([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], material=1)
    a = np.deg2rad(angle_deg)
    v_in = np.array([[SPEED * np.sin(a), 0.0, -SPEED * np.cos(a)]])
    state = jd.State.create([[0.0, 0.0, R]], R, mats, velocity=v_in, walls=walls)
    m = float(state.mass[0])
    tc = float(jd.hertz_contact_time(m, R, E / (1 - NU**2), SPEED * np.cos(a)))
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(fraction * tc))
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, brute_force=True)
    return _cast(system, dtype), _cast(state, dtype), search, tc, v_in[0]


def oblique(angle_deg: float, fraction: float, dtype=jnp.float64):
    """(normal COR, tangential COR, omega R / v_t,in, seconds per step, steps, dt/dt_crit) of one impact."""
    system, state, search, tc, v_in = oblique_scene(angle_deg, fraction, dtype)
    sim = jd.init(system, state, search, check=False)
    dt_crit = float(jd.stable_step(system, sim.state))
    n = int(np.ceil(1.3 / fraction))
    jax.block_until_ready(jd.run(system, sim, n)[0].state.position)  # compile (and warm)
    t = time.perf_counter()
    out = jd.run(system, sim, n)[0].state
    jax.block_until_ready(out.position)
    seconds = (time.perf_counter() - t) / n
    v = np.asarray(out.velocity, dtype=float)[0]
    w = np.asarray(out.angular_velocity, dtype=float)[0]
    return dict(normal_cor=-v[2] / v_in[2], tangential_cor=v[0] / v_in[0], spin=-w[1] * R / v_in[0],
                seconds_per_step=seconds, steps=n, dt_over_dt_crit=fraction * tc / dt_crit)


def run_oblique():
    rows = []
    for angle in ANGLES:
        ref = oblique(angle, REFERENCE_FRACTION)
        rows.append({"angle": angle, "fraction": REFERENCE_FRACTION, "precision": 64, **ref, "reference": True})
        for precision, dtype in ((64, jnp.float64), (32, jnp.float32)):
            for f in FRACTIONS:
                r = oblique(angle, f, dtype)
                err = {f"{k}_error": abs(r[k] - ref[k]) / abs(ref[k]) for k in ("normal_cor", "tangential_cor", "spin")}
                rows.append({"angle": angle, "fraction": f, "precision": precision, **r, **err, "reference": False})
                print(json.dumps(rows[-1]), flush=True)
    return rows


def run_skin(a: int = 8, steps: int = 3000):
    out, ref_pos = [], None
    for s in (0.2,) + tuple(x for x in SKINS if x != 0.2):  # the benchmark's skin first: the reference
        system, state, search = scenes.settle(a, skin=s * 1e-3)  # settle: R = 1 mm
        sim = jd.init(system, state, search)
        sim1, _ = jd.run(system, sim, 200)  # compile, and a list sized for the moving pack
        jax.block_until_ready(sim1.state.position)
        t = time.perf_counter()
        end, _ = jd.run(system, sim, steps)
        jax.block_until_ready(end.state.position)
        wall = time.perf_counter() - t
        pos = np.asarray(end.state.position)
        ref_pos = pos if ref_pos is None else ref_pos
        row = {"skin_over_R": s, "K": int(end.neighbours.idx.shape[1]), "ms_per_step": 1e3 * wall / steps, "max_position_difference_over_R": float(np.abs(pos - ref_pos).max() / 1e-3), "steps": steps, "N": len(pos)}
        out.append(row)
        print(json.dumps(row), flush=True)
    return sorted(out, key=lambda r: r["skin_over_R"])


def run_settle(a: int = 8):
    sys.path.insert(0, str(ROOT / "experiments"))
    from settle_benchmark import summarize

    rows = []
    for precision, dtype in ((64, jnp.float64), (32, jnp.float32)):
        for f in SETTLE_FRACTIONS:
            system, state, search = scenes.settle(a, dtype=dtype)
            dt = f * float(jd.stable_step(system, state))
            system = system.replace(dt=jnp.asarray(dt, dtype))
            sim = jd.init(system, state, search)
            steps = int(round(SETTLE_TIME / dt))
            t = time.perf_counter()
            end, _ = jd.run(system, sim, steps)
            jax.block_until_ready(end.state.position)
            wall = time.perf_counter() - t
            row = {"precision": precision, "dt_over_dt_crit": f, "dt": dt, "dt_crit": dt / f, "steps": steps, "wall_s_with_compile": wall, **summarize(end.state, None)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def _section(name: str, body: list[str]) -> None:
    """Replace (or append) the ``<!-- name:begin -->`` ... ``<!-- name:end -->`` section of docs/accuracy.md."""
    text = DOC.read_text() if DOC.exists() else "# Accuracy against the time step\n"
    block = f"<!-- {name}:begin -->\n" + "\n".join(body) + f"\n<!-- {name}:end -->"
    pattern = re.compile(rf"<!-- {name}:begin -->.*?<!-- {name}:end -->", flags=re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    DOC.write_text(text)


_STAMPS: dict = {}  # part -> stamp of its measurement (from the results file when only re-reporting)


def _stamp(part: str | None = None) -> str:
    if part in _STAMPS:
        return _STAMPS[part]
    return f"{datetime.date.today().isoformat()}, {platform.machine()}, {jax.device_count()} CPU device(s), jax {jax.__version__}"


def report_oblique(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    refs = {r["angle"]: r for r in rows if r["reference"]}
    body = ["## Oblique impacts: restitution and rebound spin against dt (`python experiments/accuracy_map.py oblique`)", "",
            f"Measured {_stamp('oblique')}. Alumina sphere on a rigid plane (Kharaz et al. 2001 parameters), Hertz + Mindlin, "
            f"mu = {MU}, e = {COR}, {SPEED} m/s. Reference: float64 at dt = t_c/{round(1 / REFERENCE_FRACTION)}. "
            "t_c is the Hertz duration at the normal speed; dt_crit is `jaxdem.stable_step`'s limit for this scene. "
            "Relative errors of the normal restitution, the tangential restitution and the rebound spin omega R / v_t,in:", "",
            "| angle | reference (e_n, e_t, spin) | dt/t_c | dt/dt_crit | steps per impact | float64 (e_n, e_t, spin) | float32 (e_n, e_t, spin) |",
            "|---|---|---|---|---|---|---|"]
    for angle in ANGLES:
        ref = refs[angle]
        for f in FRACTIONS:
            cell = {}
            for p in (64, 32):
                r = next(x for x in rows if x["angle"] == angle and x["fraction"] == f and x["precision"] == p and not x["reference"])
                cell[p] = ", ".join(f"{r[k + '_error']:.1e}" for k in ("normal_cor", "tangential_cor", "spin"))
                steps, ratio = r["steps"], r["dt_over_dt_crit"]
            refcell = f"{ref['normal_cor']:.4f}, {ref['tangential_cor']:.4f}, {ref['spin']:.4f}" if f == FRACTIONS[0] else ""
            body.append(f"| {angle:g} deg | {refcell} | {f} | {ratio:.2f} | {steps} | {cell[64]} | {cell[32]} |")
    # guideline rows: the coarsest dt from which every finer measured dt stays within the bound
    body += ["", "Largest dt/t_c with every finer measured step within 1 % / 0.1 % of the reference (worst of the three angles):", "",
             "| quantity | float64, 1 % | float64, 0.1 % | float32, 1 % | float32, 0.1 % |", "|---|---|---|---|---|"]
    for k, label in (("normal_cor", "normal restitution"), ("tangential_cor", "tangential restitution"), ("spin", "rebound spin")):
        cells = []
        for p in (64, 32):
            for bound in (1e-2, 1e-3):
                worst = []
                for angle in ANGLES:
                    ok = None
                    for f in sorted(FRACTIONS):  # finest first
                        r = next(x for x in rows if x["angle"] == angle and x["fraction"] == f and x["precision"] == p and not x["reference"])
                        if r[k + "_error"] > bound:
                            break
                        ok = f
                    worst.append(ok)
                cells.append("not reached" if any(w is None for w in worst) else f"{min(worst)}")
        body.append(f"| {label} | " + " | ".join(cells) + " |")
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
    for ax, k, label in zip(axes, ("normal_cor", "tangential_cor", "spin"), ("normal restitution", "tangential restitution", "rebound spin")):
        for angle, colour in zip(ANGLES, ("C0", "C1", "C2")):
            for p, style in ((64, "-o"), (32, "--s")):
                sel = sorted((x for x in rows if x["angle"] == angle and x["precision"] == p and not x["reference"]), key=lambda x: x["steps"])
                ax.loglog([x["steps"] for x in sel], [max(x[k + "_error"], 1e-12) for x in sel], style, color=colour, ms=4,
                          label=f"{angle:g} deg, float{p}")
        ax.axhline(1e-2, color="0.6", lw=0.8), ax.axhline(1e-3, color="0.6", lw=0.8, ls=":")
        ax.set_xlabel("steps per impact (cost)"), ax.set_title(label)
    axes[0].set_ylabel("relative error against dt -> 0")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "accuracy_oblique.png", dpi=120)
    body += ["", "![oblique impact error against cost](accuracy_oblique.png)"]
    _section("oblique", body)


def report_skin(rows):
    body = ["## Neighbour skin: cost, not accuracy (`python experiments/accuracy_map.py skin`)", "",
            f"Measured {_stamp('skin')}. Settle scene, N = {rows[0]['N']}, float64, the first {rows[0]['steps']} steps "
            "(the falling phase, when the list is rebuilt most often). Difference: the largest position difference "
            "against the run with skin = 0.2 R, in radii.", "",
            "| skin / R | slots K | ms per step | largest position difference / R |", "|---|---|---|---|"]
    for r in rows:
        body.append(f"| {r['skin_over_R']} | {r['K']} | {r['ms_per_step']:.2f} | {r['max_position_difference_over_R']:.1e} |")
    best = min(rows, key=lambda r: r["ms_per_step"])
    body += ["", f"The fastest skin here is {best['skin_over_R']} R. A thinner skin rebuilds more often (each rebuild sorts the "
             "particles into the grid), a thicker one carries more empty slots through every contact evaluation; the "
             "answer is the same to round-off whatever the skin (the list is exact: a rebuild is triggered before any "
             "particle has moved half a skin), so choose the skin for speed alone."]
    _section("skin", body)


def report_settle(rows):
    ref = next(r for r in rows if r["precision"] == 64 and r["dt_over_dt_crit"] == min(SETTLE_FRACTIONS))
    body = ["## Settle packing statistics against dt (`python experiments/accuracy_map.py settle`)", "",
            f"Measured {_stamp('settle')}. Settle scene, N = {ref['N']}, to t = {SETTLE_TIME} s; dt as a fraction of "
            f"`jaxdem.stable_step` (the benchmark's 1e-5 s is {1e-5 / ref['dt_crit']:.2f} of it, dt_crit = {ref['dt_crit']:.3g} s: "
            "the sticking Mindlin spring's limit). Differences against the float64 run at "
            f"{min(SETTLE_FRACTIONS)} dt_crit; the peers' spread among themselves is ~0.3 % (mean height) and ~1 % "
            "(coordination), the statistical noise of a chaotic flow.", "",
            "| precision | dt/dt_crit | steps | wall time [s] | mean z [mm] | max z [mm] | coordination | kinetic energy [J] | mean z diff | coordination diff |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        body.append(f"| float{r['precision']} | {r['dt_over_dt_crit']} | {r['steps']} | {r['wall_s_with_compile']:.0f} | {1e3 * r['zmean']:.3f} | "
                    f"{1e3 * r['zmax']:.2f} | {r['cn_pp']:.3f} | {r['ke_trans'] + r['ke_rot']:.2e} | "
                    f"{100 * (r['zmean'] / ref['zmean'] - 1):+.2f} % | {100 * (r['cn_pp'] / ref['cn_pp'] - 1):+.2f} % |")
    # the coarsest dt from which every finer one stays within the settle benchmark's bands (mean z 1 %, coordination 3 %)
    within = {}
    for p in (64, 32):
        ok = None
        for r in sorted((x for x in rows if x["precision"] == p), key=lambda x: x["dt_over_dt_crit"]):
            if abs(r["zmean"] / ref["zmean"] - 1) > 0.01 or abs(r["cn_pp"] / ref["cn_pp"] - 1) > 0.03:
                break
            ok = r["dt_over_dt_crit"]
        within[p] = ok
    coarsest = max(SETTLE_FRACTIONS)
    if within[64] == coarsest and within[32] == coarsest:
        tail = (f"up to the coarsest measured step, {coarsest} dt_crit, in both precisions: the stable limit is the bound. "
                "(The map of 2026-12-16, against the normal spring's limit before the Mindlin spring was counted, "
                "measured 0.64 of that limit, 1.26 of today's: mean height 4 % low, coordination 6-8 % high; "
                "`init` now refuses such a step.)")
    else:
        tail = (f"for every measured dt up to {within[64]} dt_crit in float64 and {within[32]} dt_crit in float32; beyond, "
                "the coarsest step packs the spheres measurably lower and denser (contacts are entered too deep within one step).")
    body += ["", "Within the settle benchmark's bands (mean height within 1 %, coordination within 3 % of the reference) "
             + tail + " float32 differs from float64 by no more than two float64 runs at different dt differ from each other."]
    _section("settle", body)


def main(argv=None):
    parts = (argv if argv is not None else sys.argv[1:]) or ["oblique", "skin", "settle"]
    if parts == ["report"]:  # rewrite the docs sections from the results file
        data = json.loads(RESULTS.read_text())
        _STAMPS.update(data.get("stamps", {}))
        for name, fn in (("oblique", report_oblique), ("skin", report_skin), ("settle", report_settle)):
            if name in data:
                fn(data[name])
        return
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    if "oblique" in parts:
        data["oblique"] = run_oblique()
        data.setdefault("stamps", {})["oblique"] = _stamp()
        report_oblique(data["oblique"])
    if "skin" in parts:
        data["skin"] = run_skin()
        data.setdefault("stamps", {})["skin"] = _stamp()
        report_skin(data["skin"])
    if "settle" in parts:
        data["settle"] = run_settle()
        data.setdefault("stamps", {})["settle"] = _stamp()
        report_settle(data["settle"])
    RESULTS.write_text(json.dumps(data, indent=1))


if __name__ == "__main__":
    main()
