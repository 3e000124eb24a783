"""A run described by a config, executed stage by stage into a results file; and its resumption.

This is what ``jaxdem run`` and ``jaxdem resume`` do, as Python functions:

    >>> cfg = jaxdem.config.load("configs/settle.toml")
    >>> sim, path = jaxdem.job.run(cfg)
    >>> sim, path = jaxdem.job.resume(path, extra_steps=10_000)

Each loading stage sets the wall velocities it names and runs its steps
through :func:`jaxdem.run`; every chunk of records is appended to the results
file and followed by a checkpoint (:class:`jaxdem.io.ResultsWriter`), so a
run killed at any moment resumes from its last chunk. A resumed run gives
bit-identical arrays to an uninterrupted one (tests/test_restart.py): the
checkpoint holds the complete ``SimState`` (state, contact history,
neighbour list, energy ledger) and the scene is rebuilt from the config
stored in the file.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from . import config as config_mod
from . import io, timestep
from .simulate import SimState, compensate_if_needed, init
from .simulate import run as run_steps

log = logging.getLogger("jaxdem")


def _attrs(scene: config_mod.Scene) -> dict:
    return {
        "title": scene.config.title,
        "config": json.dumps(config_mod.to_dict(scene.config)),
        "dt": float(scene.system.dt),
        "record_every": scene.record_every,
        "stages": json.dumps([{"name": n, "steps": k} for n, k, _ in scene.stages]),
        "planned_steps": scene.n_steps,
    }


def _set_walls(sim: SimState, motion: dict[int, np.ndarray]) -> SimState:
    if not motion:
        return sim
    walls = sim.state.walls
    velocity = walls.velocity
    for index, v in motion.items():
        velocity = velocity.at[index].set(jnp.asarray(v, velocity.dtype))
    return sim.replace(state=sim.state.replace(walls=walls.replace(velocity=velocity)))


def _execute(scene: config_mod.Scene, sim: SimState, writer: io.ResultsWriter, progress: bool) -> SimState:
    """Run the stages from ``sim.step`` on (stages already done are skipped)."""
    fields = tuple(scene.config.record.fields)
    start = 0
    for name, steps, motion in scene.stages:
        end = start + steps
        done = int(sim.step)
        if done < end:
            sim = _set_walls(sim, motion)
            log.info("stage '%s': steps %d-%d", name, max(start, done), end)
            sim, _ = run_steps(scene.system, sim, end - max(start, done), record_every=scene.record_every, record=fields,
                               records_per_chunk=scene.config.record.chunk, callback=writer.append, progress=progress)
        start = end
    return sim


def _log_to(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(folder / "jaxdem.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    root = logging.getLogger("jaxdem")
    root.setLevel(logging.INFO)
    if not any(isinstance(h, logging.FileHandler) and Path(h.baseFilename) == (folder / "jaxdem.log").resolve() for h in root.handlers):
        root.addHandler(handler)


def run_lab(scene: config_mod.Scene, folder: Path, progress: bool = True) -> tuple[SimState, list[Path]]:
    """Run the ``[lab]`` stages of a built scene; each stage's Dataset is written when the stage ends.

    Files: ``OUT/NAME.<k>-<test>.nc`` (netCDF via h5netcdf), strains measured
    from the start of the stage; a killed run keeps every finished stage.
    """
    from .lab import scenes
    from .lab.results import to_dataset
    from .lab.runner import begin

    cfg, system = scene.config, scene.system
    name = cfg.output.name or cfg.title
    dt = float(system.dt)
    lab = begin(system, init(system, scene.state, scene.search))
    paths = []
    for k, st in enumerate(cfg.lab.stages):
        rate = st.strain_per_step / dt
        every = cfg.lab.record_every
        log.info("lab stage %d: %s", k, st.test)
        if st.test == "isotropic":
            state0 = lab.sim.state
            h0 = np.asarray(state0.cell.shape) if state0.cell is not None else None
            lab, rec = scenes.consolidate(system, lab, st.stress, friction=st.friction, max_rate=rate, record_every=every,
                                          max_steps=st.max_steps, tolerance=st.tolerance)
            ds = to_dataset(rec, lab.sim.state, reference_shape=h0, name="isotropic")
        elif st.test == "drained_triaxial":
            lab, ds = scenes.drained_triaxial(system, lab, rate, st.strain, confining=st.stress, record_every=every)
        elif st.test == "simple_shear":
            lab, ds = scenes.simple_shear(system, lab, rate, st.strain, normal_stress=st.stress, record_every=every)
        else:
            lab, ds = getattr(scenes, st.test)(system, lab, rate, st.strain, record_every=every)
        ds.attrs.update(title=cfg.title, stage=k, test=st.test, config=json.dumps(config_mod.to_dict(cfg)), dt=dt)
        path = folder / f"{name}.{k}-{st.test}.nc"
        ds.to_netcdf(path, engine="h5netcdf")
        paths.append(path)
        log.info("lab stage %d (%s) written to %s", k, st.test, path)
    return lab.sim, paths


def _of_the_limit(scene) -> str:
    """The time step against the stable limit for the run's log, e.g. ``(0.16 of the stable step 6.38e-05 s, the
    Mindlin spring's)``; empty where no contact can form."""
    limit, rule = timestep.limiting_spring(scene.system, scene.state, scene.bonds)
    if not np.isfinite(limit):
        return ""
    return f" ({float(scene.system.dt) / limit:.2g} of the stable step {limit:.3g} s, the {rule.split(':')[0]} spring's)"


def run(cfg: config_mod.RunConfig, out: str | Path | None = None, progress: bool = True) -> tuple[SimState, Path]:
    """Build the scene of ``cfg`` and run it into ``OUT/NAME.h5`` (written as it goes).

    A config with a ``[lab]`` section runs :func:`run_lab` instead and returns
    the path of its last stage's file."""
    scene = config_mod.build(cfg)
    folder = Path(out if out is not None else cfg.output.dir)
    _log_to(folder)
    if cfg.lab is not None:
        log.info("lab test '%s': N = %d, dt = %g s%s, float%d -> %s", cfg.title, scene.state.count, float(scene.system.dt),
                 _of_the_limit(scene), cfg.precision, folder)
        sim, paths = run_lab(scene, folder, progress)
        return sim, paths[-1]
    path = folder / f"{cfg.output.name or cfg.title}.h5"
    if path.exists():
        path.unlink()
    log.info("run '%s': N = %d, %d steps of dt = %g s%s, float%d -> %s", cfg.title, scene.state.count, scene.n_steps,
             float(scene.system.dt), _of_the_limit(scene), cfg.precision, path)
    t0 = time.perf_counter()
    sim = init(scene.system, scene.state, scene.search, bonds=scene.bonds)
    with io.ResultsWriter(path, scene.state, attrs=_attrs(scene)) as writer:
        sim = _execute(scene, sim, writer, progress)
    log.info("finished in %.1f s wall time", time.perf_counter() - t0)
    if cfg.output.vtk:
        from .vtk import write_frames

        out = write_frames(folder / "vtk" / path.stem, path)
        log.info("wrote VTK files: %s", out)
    return sim, path


def resume(path: str | Path, extra_steps: int = 0, progress: bool = True) -> tuple[SimState, Path]:
    """Continue the run of a results file from its last checkpoint.

    Finishes the planned stages, then runs ``extra_steps`` more steps (in the
    last stage's conditions), appending to the same file.
    """
    path = Path(path)
    _log_to(path.parent)
    if extra_steps < 0:
        raise ValueError(f"extra_steps must be >= 0; got {extra_steps}")

    def longer(attrs):
        every = int(attrs.get("record_every", 1))
        if extra_steps % every:
            raise ValueError(f"extra_steps must be a multiple of the record interval ({every} steps); got {extra_steps}")
        return {"extra_steps": int(attrs.get("extra_steps", 0)) + extra_steps,
                "planned_steps": int(attrs.get("planned_steps", 0)) + extra_steps}

    writer, arrays, static, attrs = io.ResultsWriter.resume(path, update_attrs=longer)
    try:
        if "config" not in attrs:
            raise ValueError(f"{path}: not written by a config run (no 'config' attribute); resume it from Python with jaxdem.io.restore")
        cfg = config_mod.validate(json.loads(attrs["config"]), f"{path} (stored config)")
        scene = config_mod.build(cfg)
        name, steps, motion = scene.stages[-1]
        scene.stages[-1] = (name, steps + int(attrs["extra_steps"]), motion)
        # init's checks are off, so switch compensated positions on as the run's checked init did
        template = init(scene.system, compensate_if_needed(scene.state), scene.search, check=False, bonds=scene.bonds)
        sim = io.restore(template, arrays, static)
        log.info("resume %s at step %d (planned %d)", path, int(sim.step), scene.n_steps)
        sim = _execute(scene, sim, writer, progress)
    finally:
        writer.close()
    return sim, path
