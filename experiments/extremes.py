"""Stability at the extremes: the cases of tests/test_extremes.py, measured, into docs/accuracy.md.

    python experiments/extremes.py

Each row is a two-sphere impact at dt = t_c / 100 (the tests' ``impact``),
against its closed form (requested restitution; Hertz maximum overlap), or the
message with which jaxdem refuses or stops the case.
"""

from __future__ import annotations

import datetime
import platform
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from test_extremes import impact, measure  # noqa: E402

import jaxdem as jd  # noqa: E402

BEGIN, END = "<!-- extremes:begin -->", "<!-- extremes:end -->"


def row(case, **kw):
    separate = kw.pop("separate", True)
    try:
        system, sim, ref = impact(**kw)
        got = measure(system, sim, separate=separate)
    except ValueError as err:
        return f"| {case} | refused: {str(err)[:140]}... | |"
    e_req = kw.get("restitution", 0.5)
    if kw.get("angle"):  # oblique: the normal turns during contact, so report energy and spin
        out, m, r = got["out"], ref["m"], ref["r"]
        v, w = np.asarray(out.state.velocity), np.asarray(out.state.angular_velocity)
        after = 0.5 * np.sum(m[:, None] * v**2) + 0.5 * np.sum(0.4 * m * r**2 * np.sum(w**2, axis=1))
        before = 0.5 * m.prod() / m.sum() * kw.get("speed", 0.1) ** 2
        return f"| {case} | kinetic energy after / before = {after / before:.4f}, largest spin {np.abs(w).max():.3g} rad/s | |"
    cells = [f"e = {got['e']:.4f} (requested {e_req:g})"]
    if e_req == 1.0:
        cells.append(f"delta_max error {got['delta'] / ref['delta'] - 1:+.1e}")
    else:
        cells.append("")
    return f"| {case} | {cells[0]} | {cells[1]} |"


def main():
    rows = ["| case | outcome | Hertz overlap |", "|---|---|---|"]
    for young in (1e5, 1e12):
        rows.append(row(f"E = {young:g} Pa, elastic", young=young, speed=0.05, restitution=1.0))
        rows.append(row(f"E = {young:g} Pa, e = 0.5", young=young, speed=0.05))
    for radius in (1e-5, 1.0):
        rows.append(row(f"R = {radius:g} m, float32", radius=radius, dtype=jnp.float32))
    rows.append(row("float32 at |x| = 50 R", offset=0.05, dtype=jnp.float32))
    rows.append(row("float32 at |x| = 1000 R (compensated)", offset=1.0, dtype=jnp.float32))
    rows.append(row("float32 at |x| = 5000 R (compensated)", offset=5.0, dtype=jnp.float32))
    rows.append(row("float32 at |x| = 1e5 R", offset=100.0, dtype=jnp.float32))
    rows.append(row("float64 at |x| = 1000 R", offset=1.0))
    rows.append(row("size ratio 1:10, elastic", ratio=10.0, restitution=1.0))
    rows.append(row("delta_max / R = 0.1 (1.6 m/s), elastic", speed=1.6, restitution=1.0))
    rows.append(row("mu = 0 (Mindlin compiled), 40 deg, elastic", friction=0.0, angle=np.deg2rad(40), restitution=1.0))
    rows.append(row("mu = 1e9, 40 deg", friction=1e9, angle=np.deg2rad(40)))
    rows.append(row("e = 1e-3", restitution=1e-3, separate=False))
    rows.append(row("e = 1", restitution=1.0))
    system, sim, _ = impact()
    fast = system.replace(dt=system.dt * 200)
    try:
        jd.init(fast, sim.state)
        rows.append("| dt = 2 t_c, checked | accepted (defect) | |")
    except ValueError as err:
        rows.append(f"| dt = 2 t_c (init) | refused: {str(err)[:120]}... | |")
    sim = jd.init(fast, sim.state, jd.NeighbourSearch.for_particles(sim.state.position, sim.state.radius, brute_force=True), check=False)
    try:
        jd.run(fast, sim, 100)
        rows.append("| dt = 2 t_c, check=False | ran (defect) | |")
    except jd.SimulationError as err:
        rows.append(f"| dt = 2 t_c, init(check=False) | stopped: {err} | |")
    date = datetime.date.today().isoformat()
    text = "\n".join([BEGIN, "## Stability at the extremes (`python experiments/extremes.py`)", "",
                      f"Measured {date} on {platform.machine()} ({platform.processor() or 'cpu'}), float64 unless said; two-sphere "
                      "impacts at dt = t_c/100, E = 10 MPa, R = 1 mm, v = 0.1 m/s unless said. Each row is also a test in "
                      "`tests/test_extremes.py` (tolerances there: restitution 0.2 %, overlap 0.2 %, float32 against float64 0.2 %).", "",
                      *rows, "",
                      "Reading: stiffness over seven decades, radii over five (float32 included), a 1:10 size ratio and overlaps "
                      "of 0.1 R give the closed forms to the discretisation error of t_c/100 (overlap +5e-5). float32 is accurate "
                      "near the origin; beyond 1e-5 R_min of spacing (~80 R_min from the origin) `init` switches on compensated "
                      "positions (`jaxdem.compensated`: each coordinate keeps what its rounding cut off, the drift is an error-free "
                      "sum), which keep it as accurate up to 1e-3 R_min of spacing (~8,000 R_min); beyond that it is refused "
                      "(`simulate.check_resolution`). Plain float32 at 5000 R gives e = -0.27 (`tests/test_compensated.py`). The "
                      "overdamped end (e = 1e-3) achieves e = 0.014 whatever dt (0.0139 at t_c/100, 0.0141 at t_c/400): LIGGGHTS' "
                      "damping maps e to the damping ratio by the linear-spring relation, which Hertz contacts follow only "
                      "approximately at very small e (e = 0.05 gives 0.048 at t_c/100, 0.0495 at t_c/400). A dt above the critical step is refused by `init`, and with the check "
                      "off the run stops on the first step that violates a contact's critical step, naming the particle.",
                      "", END])
    doc = ROOT / "docs" / "accuracy.md"
    old = doc.read_text()
    new = old[: old.index(BEGIN)] + text + old[old.index(END) + len(END):] if BEGIN in old else old.rstrip() + "\n\n" + text + "\n"
    doc.write_text(new)
    print(text)


if __name__ == "__main__":
    main()
