"""Two-phase coupling of the MPS liquid with the jax-cfd gas (paper section 4.3, Fig. 12).

Every liquid step dt:
  1. classify the fluid particles (Fig. 12; colours of Fig. 14) from the local liquid volume
     fraction alpha_i (particle volumes V = l0^d scattered to the cells and gathered back) and
     the free-surface flag B (n_i < beta_fs n0, the rule of the MPS step):
       region 1, large interface:  alpha_i >= alpha_large
       region 3, free particle:    not region 1, B = 0 and n_i < free_ratio n0 (isolated)
       region 2, small interface:  the other particles with alpha_i < alpha_large
  2. regions 2 and 3: drag.  Surface particles (B = 0) of region 2 and all of region 3 are
     spheres (3D) / discs (2D) of the particle volume, diameter d = (6 V/pi)^(1/3) / (4 V/pi)^(1/2),
     mass m = rho_l V; Schiller & Naumann (1933): F = (m / tau)(u_g - v),
       tau = rho_l d^2 / (18 mu_g f),  f = 1 + 0.15 Re^0.687,  Re = rho_g |u_g - v| d / mu_g.
     Integrated exactly over dt for the pair particle / gas (mass M = rho_g dV seen through the
     unit-sum weights): w -> w exp(-(1 + m/M) dt / tau), i.e. the particle receives the impulse
     J = (m M / (m + M)) (1 - exp(-(1 + m/M) dt/tau)) (u_g - v), and the gas -J, scattered with
     the same CIC weights (mpsjax.transfer): equal and opposite, exactly.  Region-2 internal
     particles (B = -1) are shielded by their neighbours and feel the gas through MPS pressure.
  3. region 1: immersed boundary by direct forcing (Fadlun et al. 2000; Uhlmann 2005): on every
     face chi = min(1, sum_p w V_p / dV) and u_s = sum_p w V_p v_p / sum_p w V_p over the
     region-1 particles; the gas step sets u** = u* + chi (u_s - u*) before its projection.
     The momentum that gave the gas, J_f = rho_g dV (u** - u*), is returned to the region-1
     particles, particle p getting -V_p sum_f w_pf J_f / sum_q w_qf V_q (exactly -sum_f J_f).
  4. the gas is sub-cycled over dt (gas.make_gas_advance) with the drag reaction as a constant
     face acceleration and the direct forcing in every sub-step; then the liquid velocities get
     the impulses (v += J / m) and the MPS step (mpsjax.step.make_step) runs unchanged.
So the total momentum of liquid + gas changes only by external forces (gravity, walls) and by
the MPS step's own non-conservation (its pressure gradient is not antisymmetric); in a periodic
gas box with free particles it is conserved to rounding (tests/test_coupling.py).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import gas as gas_mod
from . import operators as op
from . import transfer
from .model import Model
from .state import FLUID, State
from .step import make_step

REGION_NONE, REGION_LARGE, REGION_SMALL, REGION_FREE = 0, 1, 2, 3


@dataclasses.dataclass(frozen=True)
class CouplingConfig:
    """alpha_large: volume fraction above which a particle is in the large-interface region;
    free_ratio: a surface particle with n_i < free_ratio n0 is a free particle (droplet)."""

    alpha_large: float = 0.5
    free_ratio: float = 0.3

    def __post_init__(self):
        from .config import ConfigError
        if not 0 < self.alpha_large <= 1:
            raise ConfigError(f"coupling.alpha_large: must be in (0, 1], got {self.alpha_large!r}")
        if not 0 < self.free_ratio <= 1:
            raise ConfigError(f"coupling.free_ratio: must be in (0, 1], got {self.free_ratio!r}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CoupledState:
    liquid: State
    gas: gas_mod.GasState

    def replace(self, **kw) -> CoupledState:
        return dataclasses.replace(self, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CoupledInfo:
    step: object                 # the MPS StepInfo
    gas_substeps: jax.Array      # () int32, steps the gas needed (> max_substeps: error)
    regions: jax.Array           # (4,) int32 particle counts per region (0 = not fluid)
    outside: jax.Array           # () int32 fluid particles outside the gas box (error)
    impulse_liquid: jax.Array    # (d,) coupling impulse the liquid received
    impulse_gas: jax.Array       # (d,) coupling impulse the gas received


def droplet_diameter(volume, dim):
    """Equal-volume sphere (3D) or equal-area disc (2D) diameter of a particle volume l0^d."""
    return (6.0 * volume / math.pi) ** (1.0 / 3.0) if dim == 3 else math.sqrt(4.0 * volume / math.pi)


def schiller_naumann_tau(rho_l, d, rho_g, mu_g, speed):
    """Particle response time tau = rho_l d^2 / (18 mu_g (1 + 0.15 Re^0.687)),
    Re = rho_g |w| d / mu_g (Schiller & Naumann 1933; Clift, Grace & Weber 1978, Table 5.2)."""
    re = rho_g * speed * d / mu_g
    return rho_l * d ** 2 / (18.0 * mu_g * (1.0 + 0.15 * re ** 0.687))


def classify(model: Model, gcfg: gas_mod.GasConfig, ccfg: CouplingConfig, state: State):
    """Region per particle (REGION_*), the liquid volume fraction at each particle, and the
    surface flag (n_i < beta_fs n0)."""
    fluid = state.active & (state.kind == FLUID)
    vp = model.spacing ** model.dim
    x = state.position
    alpha_cells = transfer.scatter_cells(gcfg, x, jnp.full(x.shape[0], vp / gcfg.cell_volume,
                                                           x.dtype), fluid)
    alpha = transfer.gather_cells(gcfg, x, alpha_cells)
    n0 = model.lc_n.n0
    surface = op.free_surface(state.number_density, n0, model.surface_threshold)
    free = surface & (state.number_density < ccfg.free_ratio * n0)
    large = alpha >= ccfg.alpha_large
    region = jnp.where(large, REGION_LARGE, jnp.where(free, REGION_FREE, REGION_SMALL))
    return jnp.where(fluid, region, REGION_NONE).astype(jnp.int32), alpha, surface


def make_coupled_step(model: Model, gcfg: gas_mod.GasConfig, ccfg: CouplingConfig = CouplingConfig(),
                      solid=None):
    """Return ``step(params, cstate, idx, dt, tight_capacity) -> (cstate, CoupledInfo)``.

    ``solid``: None or a tuple of d boolean face masks of a fixed solid (the nozzle body): the
    direct forcing also drives the gas to rest there, on faces the liquid does not cover; the
    momentum it takes is an external (wall) force, not returned to the liquid.

    Only for scenes that ask for the ``gas`` effect (model.effects); the MPS part is
    ``mpsjax.step.make_step(model)`` unchanged, the liquid receiving the coupling impulses as a
    velocity change before it."""
    if "gas" not in model.effects:
        raise ValueError(f"make_coupled_step: the scene's effects {model.effects} do not include "
                         "'gas'")
    if gcfg.dim != model.dim:
        raise ValueError(f"make_coupled_step: gas grid is {gcfg.dim}D, the liquid {model.dim}D")
    mps_step = make_step(model)
    advance = gas_mod.make_gas_advance(gcfg)
    vp = model.spacing ** model.dim
    dcell = gcfg.cell_volume
    dia = droplet_diameter(vp, model.dim)
    rho_g = gcfg.density
    mu_g = gcfg.density * gcfg.viscosity
    if not mu_g > 0:
        raise ValueError("make_coupled_step: the drag law needs a gas viscosity > 0")

    def step(params, cs: CoupledState, idx, dt, tight_capacity=None):
        st, gs = cs.liquid, cs.gas
        x, v = st.position, st.velocity
        dtype = v.dtype
        region, _, surface = classify(model, gcfg, ccfg, st)
        rho_l = params["density"]
        m = rho_l * vp

        # drag on region-3 particles and region-2 surface particles
        dragged = (region == REGION_FREE) | ((region == REGION_SMALL) & surface)
        ug = transfer.gather_faces(gcfg, x, gs.velocity)
        w = ug - v
        speed = jnp.sqrt(jnp.sum(w * w, axis=-1))
        tau = schiller_naumann_tau(rho_l, dia, rho_g, mu_g, speed)
        mg = rho_g * dcell
        ratio = m / mg
        mred = m * mg / (m + mg)
        j_drag = (mred * -jnp.expm1(-(1.0 + ratio) * dt / tau))[:, None] * w
        j_drag = jnp.where(dragged[:, None], j_drag, 0.0)
        accel = tuple(-f / (rho_g * dcell * dt) for f in transfer.scatter_faces(gcfg, x, j_drag))

        # direct forcing from region-1 particles
        large = region == REGION_LARGE
        vol = jnp.full(x.shape[0], vp, dtype)
        vol_f = tuple(transfer.scatter(gcfg, o, x, vol, large) for o in gcfg.offsets)
        mom_f = transfer.scatter_faces(gcfg, x, vol[:, None] * v, large)
        chi = tuple(jnp.minimum(1.0, vf / dcell) for vf in vol_f)
        has = tuple(vf > 0 for vf in vol_f)
        target = tuple(jnp.where(h, mf / jnp.where(h, vf, 1.0), 0.0)
                       for h, mf, vf in zip(has, mom_f, vol_f))
        if solid is not None:
            chi = tuple(jnp.where(jnp.asarray(s) & ~h, 1.0, c) for s, h, c in zip(solid, has, chi))
        gs_new, j_ib, need = advance(gs, dt, accel, chi, target)
        per_vol = tuple(jnp.where(h, jf / jnp.where(h, vf, 1.0), 0.0)
                        for h, jf, vf in zip(has, j_ib, vol_f))
        j_react = -vol[:, None] * transfer.gather_faces(gcfg, x, per_vol, large)

        j_liq = j_drag + j_react
        fluid = st.active & (st.kind == FLUID)
        v_kick = jnp.where(fluid[:, None], v + j_liq / m, v)
        st_new, info = mps_step(params, st.replace(velocity=v_kick), idx, dt, tight_capacity)

        counts = jnp.stack([jnp.sum(region == k) for k in range(4)]).astype(jnp.int32)
        outside = jnp.sum(fluid & ~transfer.inside(gcfg, x)).astype(jnp.int32)
        imp_gas = (rho_g * dcell * dt * jnp.stack([jnp.sum(a) for a in accel])
                   + jnp.stack([jnp.sum(j) for j in j_ib]))
        cinfo = CoupledInfo(step=info, gas_substeps=need, regions=counts, outside=outside,
                            impulse_liquid=jnp.sum(j_liq, axis=0), impulse_gas=imp_gas)
        return CoupledState(liquid=st_new, gas=gs_new), cinfo

    return step


def total_momentum(model: Model, gcfg: gas_mod.GasConfig, params, cs: CoupledState):
    """(liquid, gas) momentum vectors: sum_fluid rho_l l0^d v and rho_g dV sum_faces u."""
    st = cs.liquid
    fluid = st.active & (st.kind == FLUID)
    m = params["density"] * model.spacing ** model.dim
    p_liq = m * jnp.sum(jnp.where(fluid[:, None], st.velocity, 0.0), axis=0)
    return p_liq, gas_mod.momentum(gcfg, cs.gas)


def make_coupled_rollout(model: Model, gcfg: gas_mod.GasConfig, ccfg: CouplingConfig = CouplingConfig(),
                         n_steps: int = 10, inflow=None, solid=None):
    """A jitted fixed-dt rollout ``run(params, cstate, nbrs, dt) -> (cstate, nbrs, infos)`` of
    ``n_steps`` coupled steps (neighbour list updated inside; ``infos`` stacked per step); with
    ``inflow`` (``mpsjax.inflow.make_inflow``) ``run(params, cstate, nbrs, dt, istate) ->
    (cstate, nbrs, istate, (infos, inflow_infos))`` (``mpsjax.inflow.make_rollout``).  The
    caller checks ``nbrs.overflow``, ``infos.step.overflow``, ``infos.gas_substeps`` against
    ``gcfg.max_substeps``, ``infos.outside`` and the inflow flags: a run with any of them set
    is invalid."""
    from .inflow import make_rollout
    return make_rollout(make_coupled_step(model, gcfg, ccfg, solid), n_steps, inflow,
                        liquid=lambda c: c.liquid, with_liquid=lambda c, s: c.replace(liquid=s))


# --------------------------------------------------------------------------------------------
# The liquid jet (issue 5, paper sec. 4.3): scene data, probes and the coupled driver.

def build_jet(cfg, scene):
    """Scene data of a jet scene (``jet2d``): a nozzle channel along +x (exit at x = 0, opening
    ``geometry.width``, fluid moving at ``geometry.velocity``), the preallocated inactive slots
    for the inflow, and the gas box (``SceneData.extra``: active, nozzle, gas).  The probes take
    (CoupledState, n0, idx): see ``jet_probes``."""
    from .inflow import Nozzle
    from .scenes import SceneData
    g = scene.geom(cfg)
    d = scene.dim
    l0 = float(scene.setting(cfg, "particles.spacing"))
    t_end = float(scene.setting(cfg, "time.t_end"))
    re = max(cfg["particles"]["re_number_density"], cfg["particles"]["re_laplacian"]) * l0
    layers = 1 + math.ceil(re / l0 - 1e-9)
    nz = Nozzle(dim=d, axis=0, exit=0.0, centre=(0.0,) * (d - 1), width=g["width"],
                length=max(g["channel_length"], re), velocity=g["velocity"], spacing=l0,
                layers=layers)
    pos, vel, kind, active = nz.particles(nz.slots_for(t_end))
    gs = cfg["gas"]
    per_mm = gs["cells_per_mm"]
    upstream = nz.inlet - layers * l0 - 2e-4
    lengths = [g["box_length"] - upstream] + [g["box_height"]] * (d - 1)
    shape = tuple(max(8, round(L * 1e3 * per_mm)) for L in lengths)
    domain = ((upstream, g["box_length"]),) + ((-0.5 * g["box_height"], 0.5 * g["box_height"]),) * (d - 1)
    # gas.boundaries: gas.GasConfig boundaries per axis (the jet yamls open every side,
    # pressure outflow: docs/two_phase.md); default a periodic jet axis and walls across, with
    # the sponge (gas.sponge_cells, gas.sponge_rate) at the far end, which only a periodic axis gets
    bnd = gs["boundaries"] or ["periodic"] + ["wall"] * (d - 1)
    bnd = tuple(tuple(b) if isinstance(b, list) else b for b in bnd)
    sponge_cells = min(int(gs["sponge_cells"]), shape[0] // 2)
    periodic_axis = bnd[0] == "periodic"
    gcfg = gas_mod.GasConfig(shape=shape, domain=domain, boundaries=bnd,
                             density=gs["density"], viscosity=gs["viscosity"],
                             courant=gs["courant"], viscous_number=gs["viscous_number"],
                             max_substeps=int(gs["max_substeps"]),
                             ib_iterations=int(gs["ib_iterations"]),
                             reference_pressure=float(gs["reference_pressure"]),
                             sponge=((0, "upper", sponge_cells, gs["sponge_rate"]),)
                             if periodic_axis and sponge_cells > 0 and gs["sponge_rate"] > 0 else ())
    ccfg = CouplingConfig(**cfg["coupling"])
    rho = cfg["fluid"]["density"]
    probes = jet_probes(nz, gcfg, l0, re, rho)
    return SceneData(pos, vel, kind, nz.velocity, rho * nz.velocity ** 2, probes,
                     {"velocity": nz.velocity, "injection_rate": nz.rate()},
                     extra={"active": active, "nozzle": nz, "gas": gcfg, "coupling": ccfg})


def nozzle_solid(gcfg, nozzle):
    """Face masks of the nozzle body seen by the gas: the faces upstream of the exit plane and
    outside the opening (|lateral| > width/2), i.e. a plate around the channel.  Without it the
    periodic jet axis would let the gas in every cross-section through the jet flow back around
    it (incompressibility carries the jet's volume flux through every section)."""
    half = 0.5 * nozzle.width
    out = []
    for comp in range(gcfg.dim):
        mesh = gas_mod.face_coordinates(gcfg, comp)
        lateral = np.zeros(gcfg.shape, bool)
        for a, c in zip(nozzle.lateral_axes, nozzle.centre):
            lateral |= np.abs(np.asarray(mesh[a]) - c) > half
        out.append(lateral & (np.asarray(mesh[nozzle.axis]) < nozzle.exit))
    return tuple(out)


def clusters(state: State, idx, radius, far):
    """(label, root) of the connected components of the fluid particles, two particles linked
    when closer than ``radius``: label propagation (each label the minimum over the linked
    neighbours, with pointer jumping) until nothing changes."""
    n = state.position.shape[0]
    fluid = state.active & (state.kind == FLUID)
    pr = op.pairs(state.position, idx, state.active, far)
    link = pr.valid & (pr.r < radius) & fluid[:, None] & fluid[pr.j]
    ids = jnp.arange(n)
    lab0 = jnp.where(fluid, ids, n)

    def body(c):
        lab, _ = c
        m = jnp.minimum(lab, jnp.min(jnp.where(link, lab[pr.j], n), axis=1))
        m = jnp.where(fluid, m[jnp.minimum(m, n - 1)], n)          # pointer jumping
        return m, jnp.any(m != lab)

    lab, _ = jax.lax.while_loop(lambda c: c[1], body, (lab0, jnp.asarray(True)))
    return lab, fluid & (lab == ids)


def jet_probes(nozzle, gcfg, l0, re, rho_l):
    """The jet probes, each f(CoupledState, n0, idx) -> scalar:
    penetration: furthest liquid from the exit along the jet, max (x - x_exit) + l0/2 (0 at
    t = 0); n_droplets: connected liquid clusters (links closer than r_e) not attached to the
    nozzle (no particle inside the channel); gas_speed_max: largest gas speed at the centres
    of the gas cells (liquid volume fraction < 0.5, outside the nozzle opening upstream of the
    exit; face values averaged to the centres); momentum_liquid, momentum_gas: along the jet
    axis (``total_momentum``)."""
    ax, far = nozzle.axis, 10.0 * re
    vp = l0 ** nozzle.dim

    def penetration(cs, n0, idx):
        st = cs.liquid
        f = st.active & (st.kind == FLUID)
        return jnp.maximum(jnp.max(jnp.where(f, st.position[:, ax], -jnp.inf)) - nozzle.exit
                           + 0.5 * l0, 0.0)

    def n_droplets(cs, n0, idx):
        st = cs.liquid
        lab, root = clusters(st, idx, re, far)
        n = st.position.shape[0]
        inside = st.active & (st.kind == FLUID) & (st.position[:, ax] < nozzle.exit)
        attached = jnp.zeros(n + 1, bool).at[lab].max(inside)[:n]
        return jnp.sum(root & ~attached).astype(st.position.dtype)

    centres = gas_mod.cell_coordinates(gcfg)
    in_nozzle = centres[ax] < nozzle.exit    # upstream of the exit plane: nozzle body and
    for a in nozzle.lateral_axes:            # channel, where the grid gas is fictitious
        in_nozzle = in_nozzle & (jnp.abs(centres[a]) < 0.5 * nozzle.width)

    def gas_speed_max(cs, n0, idx):
        # over the gas outside the liquid: not where the liquid covers a cell (volume fraction
        # >= 0.5) and not inside the nozzle opening upstream of the exit
        st = cs.liquid
        f = st.active & (st.kind == FLUID)
        frac = transfer.scatter_cells(gcfg, st.position, jnp.full(f.shape, vp / gcfg.cell_volume,
                                                                  st.position.dtype), f)
        speed2 = jnp.sum(gas_mod.cell_velocity(gcfg, cs.gas) ** 2, axis=-1)
        gas = (frac < 0.5) & ~in_nozzle
        return jnp.sqrt(jnp.max(jnp.where(gas, speed2, 0.0)))

    def momentum_liquid(cs, n0, idx):
        st = cs.liquid
        f = st.active & (st.kind == FLUID)
        return rho_l * vp * jnp.sum(jnp.where(f, st.velocity[:, ax], 0.0))

    def momentum_gas(cs, n0, idx):
        return gas_mod.momentum(gcfg, cs.gas)[ax]

    return {"penetration": penetration, "n_droplets": n_droplets, "gas_speed_max": gas_speed_max,
            "momentum_liquid": momentum_liquid, "momentum_gas": momentum_gas}


def simulate_coupled(b, progress=None, output_times=(), on_output=None, after_chunk=None,
                     resume=None, max_reallocations=20, on_coupled=None):
    """Run a gas scene (``'gas' in b.model.effects``) to ``t_end`` with fixed-dt chunks of
    ``time.chunk`` coupled steps (``make_coupled_rollout`` with the scene's inflow); returns an
    ``integrate.Result`` with one row per step (the standard columns and the scene's probes).

    dt = min(courant l0 / U, viscous_number l0^2 / nu, dt_max) with U the scene's velocity
    scale (the jet speed), shrunk so that a whole number of chunks ends on t_end.  A chunk on
    an overflowed neighbour list is redone with a larger list.  Stops as ``failed`` on a CG
    failure, non-finite values, gas sub-steps over gas.max_substeps, liquid outside the gas
    box, or an inflow error; as ``diverged`` on the velocity/pressure limits.  Snapshots
    (``on_output``) at the chunk ends that pass an output time and at the end.
    ``after_chunk(run)`` is called after every accepted chunk with an ``integrate.RunState``
    whose ``aux`` holds the gas and inflow states (``mpsjax.checkpoint.save`` writes it); a true
    return stops the run as ``interrupted``; ``resume`` (such a RunState, e.g. from
    ``checkpoint.restore``) continues it exactly.  ``on_coupled(cstate)`` is called with the
    final CoupledState (liquid and gas)."""
    import time as _time

    from . import inflow as inflow_mod
    from . import neighbors
    from .integrate import Result

    cfg, model, params = b.config, b.model, b.params
    extra = b.scene.extra
    nz, gcfg = extra["nozzle"], extra["gas"]
    l0, n0 = model.spacing, model.lc_n.n0
    dtype = b.state.position.dtype
    st0 = b.state.replace(active=jnp.asarray(extra["active"]) & b.state.active)
    st0 = st0.replace(number_density=jnp.where(st0.active, st0.number_density, n0),
                      n_init=jnp.where(st0.active, st0.n_init, n0))
    cs = CoupledState(liquid=st0, gas=gas_mod.make_gas_state(gcfg, dtype=dtype))
    t_end, lim = b.limits.t_end, b.limits
    nu = float(params["viscosity"])
    dt0 = min(model.courant * l0 / b.scene.velocity_scale, model.dt_max,
              model.viscous_number * l0 ** 2 / nu if nu > 0 else math.inf)
    length = int(cfg["time"]["chunk"])
    n_chunks = max(1, math.ceil(t_end / (dt0 * length) - 1e-9))
    dt = t_end / (n_chunks * length)
    names = tuple(b.probes)
    step = make_coupled_step(model, gcfg, extra["coupling"], nozzle_solid(gcfg, nz))

    def step_rows(params, c, idx, dt, tight=None):
        c2, info = step(params, c, idx, dt, tight)
        s = c2.liquid
        f = s.active & (s.kind == FLUID)
        row = dict(time=s.time, dt=jnp.asarray(dt, dtype), cg_iterations=info.step.solve.iterations,
                   cg_residual=info.step.solve.residual,
                   u_max=jnp.sqrt(jnp.max(jnp.where(f, jnp.sum(s.velocity ** 2, -1), 0.0))),
                   p_abs_max=jnp.max(jnp.abs(jnp.where(s.active, s.pressure, 0.0))),
                   n_ratio_max=jnp.max(jnp.where(f, s.number_density, 0.0)) / n0,
                   **{k: b.probes[k](c2, n0, idx) for k in names})
        return c2, (info, row)

    run = inflow_mod.make_rollout(step_rows, length, inflow_mod.make_inflow(nz, n0),
                                  liquid=lambda c: c.liquid,
                                  with_liquid=lambda c, s: c.replace(liquid=s))
    skin = cfg["neighbors"]["skin"] * l0
    nb = neighbors.allocate(cs.liquid.position, cs.liquid.active, model.r_search, skin,
                            capacity_factor=max(2.0, cfg["neighbors"]["capacity_factor"]),
                            backend=cfg["neighbors"]["backend"])
    ist = inflow_mod.init_state(nz, dtype)
    rows, status, reason, realloc, steps = [], "completed", "", 0, 0
    k_out = chunk = 0
    wall0 = compile0 = 0.0
    if resume is not None:
        cs, nb, ist, chunk = _from_run_state(resume, gcfg)
        rows, realloc, steps, k_out = list(resume.rows), resume.reallocations, int(resume.carry.steps), resume.next_stop
        wall0, compile0 = resume.wall_time_s, resume.compile_time_s
    t_wall = _time.monotonic()
    compiled = run.lower(params, cs, nb, dt, ist).compile()
    compile_s = _time.monotonic() - t_wall
    outs = sorted(t for t in output_times if 0 < t < t_end)
    while chunk < n_chunks:
        c_new, nb_new, ist_new, ((cinfo, crow), finfo) = compiled(params, cs, nb, dt, ist)
        if bool(nb_new.overflow) or bool(jnp.any(cinfo.step.overflow)):
            realloc += 1
            if realloc > max_reallocations:
                status, reason = "failed", "neighbour list overflowed too often"
                break
            nb = neighbors.grow(nb_new, cs.liquid.position, cs.liquid.active,
                                tight=not bool(nb_new.overflow))
            compiled = run.lower(params, cs, nb, dt, ist).compile()
            continue
        crow = {k: np.asarray(v) for k, v in crow.items()}
        checks = [
            (~np.isfinite(crow["u_max"]) | ~np.isfinite(crow["p_abs_max"]), "failed",
             "non-finite position, velocity or pressure"),
            (~np.asarray(cinfo.step.solve.converged), "failed",
             "pressure solve did not reach pressure.tolerance within pressure.max_iterations"),
            (np.asarray(cinfo.gas_substeps) > gcfg.max_substeps, "failed",
             "the gas needed more sub-steps than gas max_substeps"),
            (np.asarray(cinfo.outside) > 0, "failed", "liquid left the gas box"),
            (np.asarray(finfo.missed) | np.asarray(finfo.out_of_slots), "failed",
             "inflow: a layer was missed (u dt > l0) or the preallocated slots ran out"),
            (crow["u_max"] > lim.velocity_max, "diverged",
             "velocity blow-up: |u| above divergence.velocity_factor x the scene's velocity scale"),
            (crow["p_abs_max"] > lim.pressure_max, "diverged",
             "pressure blow-up: |p| above divergence.pressure_factor x the scene's pressure scale"),
        ]
        bad = [(int(np.argmax(m)), s, r) for m, s, r in checks if np.any(m)]
        if bad:
            first, status, reason = min(bad)
            rows.append({k: v[: first + 1] for k, v in crow.items()})
            steps += first + 1
            cs = c_new
            break
        rows.append(crow)
        steps += length
        cs, nb, ist = c_new, nb_new, ist_new
        chunk += 1
        t = float(cs.liquid.time)
        if on_output is not None and k_out < len(outs) and t >= outs[k_out] - 1e-12 * t_end:
            while k_out < len(outs) and t >= outs[k_out] - 1e-12 * t_end:
                k_out += 1
            on_output(cs.liquid, k_out)
        if after_chunk is not None and chunk < n_chunks:
            snap = _run_state(cs, nb, ist, rows, k_out, realloc, steps, chunk,
                              wall0 + _time.monotonic() - t_wall - compile_s, compile0 + compile_s)
            if after_chunk(snap):
                status, reason = "interrupted", "stopped on request (checkpoint written)"
                break
    if status == "completed" and on_output is not None:
        on_output(cs.liquid, len(outs) + 1)
    if on_coupled is not None:
        on_coupled(cs)
    wall = wall0 + _time.monotonic() - t_wall - compile_s
    allrows = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]} if rows else {}
    it = allrows.get("cg_iterations", np.zeros(1))
    return Result(status=status, reason=reason, state=cs.liquid, rows=allrows, steps=steps,
                  cg_iterations_mean=float(np.mean(it)), cg_iterations_max=int(np.max(it)),
                  max_abs_pressure=float(np.max(allrows.get("p_abs_max", np.zeros(1)))),
                  wall_time_s=wall, compile_time_s=compile0 + compile_s, reallocations=realloc)


def _run_state(cs, nb, ist, rows, k_out, realloc, steps, chunk, wall, compile_s):
    """The coupled driver's position as an ``integrate.RunState`` (checkpointable): the liquid
    and neighbour list in the carry, the gas and inflow states and the chunk index in ``aux``."""
    from .integrate import RUNNING, Carry, RunState
    it = np.concatenate([r["cg_iterations"] for r in rows]) if rows else np.zeros(1, np.int32)
    pm = np.concatenate([r["p_abs_max"] for r in rows]) if rows else np.zeros(1)
    carry = Carry(cs.liquid, nb, jnp.asarray(RUNNING, jnp.int32), jnp.asarray(steps, jnp.int32),
                  jnp.asarray(int(np.sum(it)), jnp.int32), jnp.asarray(int(np.max(it)), jnp.int32),
                  jnp.asarray(float(np.max(pm)), cs.liquid.position.dtype))
    aux = {"gas": {**{f"u{i}": u for i, u in enumerate(cs.gas.velocity)},
                   "pressure": cs.gas.pressure, "time": cs.gas.time},
           "inflow": {"upstream": ist.upstream},
           "driver": {"chunk": np.asarray(chunk, np.int32)}}
    return RunState(carry, list(rows), k_out, realloc, wall, compile_s, aux)


def _from_run_state(run, gcfg):
    """(CoupledState, neighbour list, InflowState, chunk index) of a ``_run_state``."""
    from .inflow import InflowState
    aux = run.aux
    if not aux or "gas" not in aux:
        raise ValueError("resume: the checkpoint holds no gas state (not a gas scene's run)")
    g = aux["gas"]
    gs = gas_mod.GasState(velocity=tuple(jnp.asarray(g[f"u{i}"]) for i in range(gcfg.dim)),
                          pressure=jnp.asarray(g["pressure"]), time=jnp.asarray(g["time"]))
    cs = CoupledState(liquid=run.carry.state, gas=gs)
    return (cs, run.carry.nbrs, InflowState(upstream=jnp.asarray(aux["inflow"]["upstream"])),
            int(aux["driver"]["chunk"]))
