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

from . import driver
from . import gas as gas_mod
from . import inflow as inflow_mod
from . import operators as op
from . import transfer
from .errors import ConfigError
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
    return (6.0 * volume / math.pi) ** (1.0 / 3.0) if dim == 3 else (4.0 * volume / math.pi) ** 0.5


def schiller_naumann_tau(rho_l, d, rho_g, mu_g, speed):
    """Particle response time tau = rho_l d^2 / (18 mu_g (1 + 0.15 Re^0.687)),
    Re = rho_g |w| d / mu_g (Schiller & Naumann 1933; Clift, Grace & Weber 1978, Table 5.2)."""
    re = rho_g * speed * d / mu_g
    return rho_l * d ** 2 / (18.0 * mu_g * (1.0 + 0.15 * re ** 0.687))


def liquid_fraction(gcfg: gas_mod.GasConfig, state: State, volume):
    """Liquid volume fraction per gas cell: the fluid particles' volumes ``volume`` (l0^d)
    scattered to the cells (CIC weights, mpsjax.transfer) over the cell volume."""
    fluid = state.active & (state.kind == FLUID)
    x = state.position
    return transfer.scatter_cells(gcfg, x, jnp.full(x.shape[0], volume / gcfg.cell_volume,
                                                    x.dtype), fluid)


def classify(model: Model, gcfg: gas_mod.GasConfig, ccfg: CouplingConfig, state: State):
    """Region per particle (REGION_*), the liquid volume fraction at each particle, and the
    surface flag (n_i < beta_fs n0)."""
    fluid = state.active & (state.kind == FLUID)
    x = state.position
    alpha = transfer.gather_cells(gcfg, x, liquid_fraction(gcfg, state, model.spacing ** model.dim))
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


def nozzle_solid(gcfg, nozzle):
    """Face masks of the nozzle body seen by the gas: the faces upstream of the exit plane and
    outside the opening (|lateral| > width/2), i.e. a plate around the channel.  Without it the
    periodic jet axis would let the gas in every cross-section through the jet flow back around
    it (incompressibility carries the jet's volume flux through every section).  A box whose
    upstream side is a gas ``inflow`` (a co-flow) gets a pipe instead of the plate: only the
    faces within the nozzle's wall layers (width/2 < max |lateral| <= width/2 + layers l0), so
    the co-flow passes around it."""
    half = 0.5 * nozzle.width
    pipe = gcfg.sides[nozzle.axis][0] == "inflow"
    out = []
    for comp in range(gcfg.dim):
        mesh = gas_mod.face_coordinates(gcfg, comp)
        lateral = np.zeros(gcfg.shape)
        for a, c in zip(nozzle.lateral_axes, nozzle.centre):
            lateral = np.maximum(lateral, np.abs(np.asarray(mesh[a]) - c))
        body = lateral > half
        if pipe:
            body &= lateral <= half + nozzle.layers * nozzle.spacing
        out.append(body & (np.asarray(mesh[nozzle.axis]) < nozzle.exit))
    return tuple(out)




@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CoupledAux:
    """The coupled system's part of the driver's carry beside the liquid particles."""

    gas: gas_mod.GasState
    inflow: inflow_mod.InflowState


def coupled_system(model: Model, jet, probes) -> driver.System:
    """The liquid + gas + inflow system of a jet scene (``jet``: its ``scenes.JetSetup``) for
    ``mpsjax.driver``: every step the coupled step (``make_coupled_step``, the nozzle body a
    solid for the gas), then the inflow (``inflow.make_inflow``: the channel driven as a plug,
    a layer injected when due; the list rebuilt after an injection).  The row, the detector and
    the probes (f(CoupledState, n0, idx)) see the liquid and gas after the coupled step, before
    the inflow drives the channel.  Gas sub-steps above gas.max_substeps, liquid outside the
    gas box and an inflow error stop the run as failed."""
    gcfg, nz = jet.gas, jet.nozzle
    n0 = model.lc_n.n0
    step = inflow_mod.with_inflow(
        make_coupled_step(model, gcfg, jet.coupling, nozzle_solid(gcfg, nz)),
        inflow_mod.make_inflow(nz, n0), liquid=lambda c: c.liquid,
        with_liquid=lambda c, s: c.replace(liquid=s))

    def advance(params, st, aux: CoupledAux, nbrs, dt):
        c, cs, ist, nb, cinfo, finfo = step(params, CoupledState(st, aux.gas), aux.inflow, nbrs, dt)
        code = jnp.asarray(driver.RUNNING, jnp.int32)
        for cond, k in ((finfo.missed | finfo.out_of_slots, driver.INFLOW),
                        (cinfo.outside > 0, driver.OUTSIDE),
                        (cinfo.gas_substeps > gcfg.max_substeps, driver.GAS_SUBSTEPS)):
            code = jnp.where(cond, k, code)
        return driver.Advanced(c.liquid, CoupledAux(cs.gas, ist), nb, cinfo.step, cs.liquid, cs,
                               code)

    def init(st: State):
        dtype = st.position.dtype
        st = st.replace(number_density=jnp.where(st.active, st.number_density, n0),
                        n_init=jnp.where(st.active, st.n_init, n0))
        return st, CoupledAux(gas_mod.make_gas_state(gcfg, dtype=dtype),
                              inflow_mod.init_state(nz, dtype))

    # inflow adds particles: more spare room in the list
    return driver.System(model, advance, dict(probes), init=init, capacity_factor_min=2.0)


def jet_dt(model: Model, params, speed, t_end, length) -> float:
    """The coupled jet's fixed dt: the Courant dt of the jet speed (the scene's velocity
    scale), shrunk so that a whole number of chunks ends on t_end (``driver.chunked_dt``)."""
    return driver.chunked_dt(model, float(params["viscosity"]), speed, t_end, length)
