"""The Python API the CLI and notebooks use: load_config, build, simulate, write outputs."""
from __future__ import annotations

import csv
import dataclasses
import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import operators as op
from . import neighbors
from .config import ConfigError
from .integrate import Limits, Result, simulate as _simulate
from .kernels import KERNELS
from .model import Model, make_params
from .scenes import SCENES, SceneData
from .scheme import Scheme
from .state import State, make_state


@dataclasses.dataclass
class Built:
    """Everything a run needs, built from a resolved config."""

    config: dict
    model: Model
    params: dict
    state: State
    limits: Limits
    probes: dict
    scene: SceneData

    @property
    def step(self):
        from .step import make_step
        return make_step(self.model)


def dtype_of(cfg):
    return jnp.float64 if cfg["precision"] == "float64" else jnp.float32


def build(cfg: dict) -> Built:
    """Build the initial state, model, parameters and probes of a resolved config."""
    scene = SCENES[cfg["scene"]]
    dtype = dtype_of(cfg)
    scheme = Scheme.from_name(cfg["scheme"])
    kernel = KERNELS[scheme.kernel]
    d = scene.dim
    l0 = float(scene.setting(cfg, "particles.spacing"))
    re_n = cfg["particles"]["re_number_density"] * l0
    re_lap = cfg["particles"]["re_laplacian"] * l0
    norm = cfg["pressure"]["normalisation"]
    lc_n = op.lattice_constants(kernel, re_n, l0, d, norm)
    lc_lap = op.lattice_constants(kernel, re_lap, l0, d, norm)
    data = scene.builder(cfg, scene)
    effects = tuple(cfg["effects"] if cfg["effects"] is not None else scene.effects)
    if scheme.anticlustering and "anticlustering" not in effects:
        effects = effects + ("anticlustering",)
    if not scheme.anticlustering:
        effects = tuple(e for e in effects if e != "anticlustering")
    t_end = float(scene.setting(cfg, "time.t_end"))
    dt_max = float(scene.setting(cfg, "time.dt_max"))
    tm, pr = cfg["time"], cfg["pressure"]
    if tm["dt_min"] >= dt_max:
        raise ConfigError(f"time.dt_min: {tm['dt_min']} must be below time.dt_max ({dt_max})")
    model = Model(
        scheme=scheme, dim=d, spacing=l0, re_n=re_n, re_lap=re_lap, lc_n=lc_n, lc_lap=lc_lap,
        effects=effects, surface_threshold=pr["surface_threshold"], ecs_gamma=pr["ecs_gamma"],
        gc_det_min=pr["gc_det_min"], cg_tolerance=pr["tolerance"],
        cg_max_iterations=int(pr["max_iterations"]),
        ac_distance_ratio=cfg["anticlustering"]["distance_ratio"], courant=tm["courant"],
        dt_min=tm["dt_min"], dt_max=dt_max, viscous_number=tm["viscous_number"])
    gravity = scene.setting(cfg, "gravity")
    cs = cfg["anticlustering"]["sound_speed"]
    cs = 10.0 * data.velocity_scale if cs is None else cs
    params = make_params(cfg["fluid"]["density"], cfg["fluid"]["viscosity"], gravity,
                         cfg["anticlustering"]["alpha"], cfg["anticlustering"]["beta"], cs, dtype)
    state = make_state(data.position, data.velocity, data.kind, dtype)
    # initial number density (n^k of the first step, and (n_i)_s of eq. 11)
    nb = neighbors.allocate(state.position, state.active, re_n, 0.0)
    pr0 = op.pairs(state.position, nb.idx, state.active, model.far)
    n_init = op.number_density(pr0, kernel, re_n)
    state = state.replace(n_init=n_init, number_density=n_init)
    dv = cfg["divergence"]
    limits = Limits(t_end=t_end, pressure_max=dv["pressure_factor"] * data.pressure_scale,
                    velocity_max=dv["velocity_factor"] * data.velocity_scale,
                    n_ratio_max=dv["n_ratio_max"])
    return Built(cfg, model, params, state, limits, data.probes, data)


def simulate(cfg_or_built, progress=None) -> Result:
    """Run a config (dict) or a ``Built`` to its end; returns an integrate.Result."""
    b = cfg_or_built if isinstance(cfg_or_built, Built) else build(cfg_or_built)
    cfg = b.config
    return _simulate(b.model, b.params, b.state, b.limits, b.probes,
                     chunk_length=int(cfg["time"]["chunk"]),
                     skin=cfg["neighbors"]["skin"] * b.model.spacing,
                     capacity_factor=cfg["neighbors"]["capacity_factor"], progress=progress,
                     backend=cfg["neighbors"]["backend"])


def summary(b: Built, res: Result) -> dict:
    return {
        "status": res.status,
        "reason": res.reason,
        "t_reached": float(res.state.time),
        "steps": res.steps,
        "n_particles": int(np.sum(np.asarray(res.state.active))),
        "n_fluid": int(np.sum(np.asarray(res.state.fluid))),
        "scene": b.config["scene"],
        "scheme": b.model.scheme.name,
        "precision": b.config["precision"],
        "spacing": b.model.spacing,
        "wall_time_s": res.wall_time_s,
        "compile_time_s": res.compile_time_s,
        "cg_iterations_mean": res.cg_iterations_mean,
        "cg_iterations_max": res.cg_iterations_max,
        "max_abs_pressure": res.max_abs_pressure,
        "neighbor_reallocations": res.reallocations,
        "particle_steps_per_s": res.steps * int(np.sum(np.asarray(res.state.active)))
        / max(res.wall_time_s, 1e-12),
        "exact": b.scene.exact,
        "jax_version": jax.__version__,
        "device": str(jax.devices()[0]),
    }


def _atomic_write(path: Path, text: str):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_outputs(out_dir, b: Built, res: Result) -> dict:
    """Write summary.json, probes.csv and the resolved config.yaml into ``out_dir``."""
    import io
    import yaml
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = summary(b, res)
    _atomic_write(out / "summary.json", json.dumps(s, indent=2))
    cols = ["time", *b.probes.keys(), "dt", "cg_iterations", "cg_residual", "u_max", "p_abs_max",
            "n_ratio_max"]
    every = int(b.config["output"]["probe_every"])
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    n = len(res.rows.get("time", []))
    for i in range(n):
        if i % every == 0 or i == n - 1:
            w.writerow([repr(float(res.rows[c][i])) for c in cols])
    _atomic_write(out / "probes.csv", buf.getvalue())
    _atomic_write(out / "config.yaml", yaml.safe_dump(b.config, sort_keys=False))
    return s
