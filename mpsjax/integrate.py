"""Time integration: Courant-limited dt, many steps per jitted ``lax.scan`` chunk, neighbour
rebuilds with overflow/skin checks (a chunk computed on an invalid list is discarded and redone
with a larger list), and the divergence detector."""
from __future__ import annotations

import dataclasses
import time as _time
from typing import Callable, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors
from .model import Model
from .state import FLUID, State
from .step import make_step

RUNNING, DONE, REDO_OVERFLOW, REDO_SKIN = 0, 1, 2, 3
NONFINITE, CG_FAIL, P_BLOWUP, U_BLOWUP, DT_MIN, N_RANGE = 10, 11, 12, 13, 14, 15
REASONS = {
    NONFINITE: "non-finite position, velocity or pressure",
    CG_FAIL: "pressure solve did not reach pressure.tolerance within pressure.max_iterations",
    P_BLOWUP: "pressure blow-up: |p| above divergence.pressure_factor x the scene's pressure scale",
    U_BLOWUP: "velocity blow-up: |u| above divergence.velocity_factor x the scene's velocity scale",
    DT_MIN: "velocity blow-up: the Courant time step fell below time.dt_min",
    N_RANGE: "number density out of range: n*/n0 above divergence.n_ratio_max",
}


@dataclasses.dataclass(frozen=True)
class Limits:
    t_end: float
    pressure_max: float
    velocity_max: float
    n_ratio_max: float


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    state: State
    nbrs: neighbors.NeighborList
    code: jax.Array
    steps: jax.Array
    cg_sum: jax.Array
    cg_max: jax.Array
    p_absmax: jax.Array


def init_carry(state, nbrs) -> Carry:
    z = jnp.asarray(0, jnp.int32)
    return Carry(state, nbrs, z, z, z, z, jnp.zeros((), state.pressure.dtype))


def time_step(model: Model, params, state: State, t_end):
    """dt = min(courant l0/|u|max, viscous_number l0^2/nu, dt_max), the last two steps sharing
    the remainder to t_end; also returns the Courant value before clipping (dt_min check)."""
    fluid = state.active & (state.kind == FLUID)
    umax = jnp.sqrt(jnp.max(jnp.where(fluid, jnp.sum(state.velocity**2, -1), 0.0)))
    tiny = jnp.finfo(state.velocity.dtype).tiny
    dt_c = model.courant * model.spacing / jnp.maximum(umax, tiny)
    nu = params["viscosity"]
    dt_v = jnp.where(nu > 0, model.viscous_number * model.spacing**2 / jnp.where(nu > 0, nu, 1.0),
                     jnp.inf)
    dt = jnp.minimum(jnp.minimum(dt_c, dt_v), model.dt_max)
    # reach t_end without a sliver of a last step (the projection's pressure scales with 1/dt
    # times the divergence left in u*, so a tiny last step gives a spurious pressure spike):
    # the last two steps share the remainder when it is less than 2 dt
    rem = t_end - state.time
    dt = jnp.where(rem <= dt, rem, jnp.where(rem < 2 * dt, 0.5 * rem, dt))
    return dt, jnp.minimum(dt_c, dt_v)


def make_chunk(model: Model, limits: Limits, probes: Dict[str, Callable], length: int):
    """A jitted function (params, carry, t_target) -> (carry, rows) advancing up to ``length``
    steps; the step sizes land exactly on ``t_target`` (an output time or t_end), where the code
    becomes DONE."""
    step = make_step(model)
    names = tuple(probes)
    n0 = model.lc_n.n0
    eps_t = 1e-9 * limits.t_end

    def one(params, c: Carry, t_target):
        s = c.state
        dt, dt_courant = time_step(model, params, s, t_target)
        act = s.active
        # the list is used at r^n and at r* = r^n + dt u*: keep room for the move (see
        # neighbors._check), and check r* afterwards
        nbrs = neighbors.update(c.nbrs, s.position, act, velocity=s.velocity, dt=dt)
        new, info = step(params, s, nbrs.idx, dt, nbrs.tight_capacity)
        valid = neighbors.still_valid(nbrs, info.position_star, act)
        fluid = new.active & (new.kind == FLUID)
        finite = (jnp.all(jnp.isfinite(new.position)) & jnp.all(jnp.isfinite(new.velocity))
                  & jnp.all(jnp.isfinite(new.pressure)))
        pmax = jnp.max(jnp.abs(jnp.where(new.active, new.pressure, 0.0)))
        u_new = jnp.sqrt(jnp.max(jnp.where(fluid, jnp.sum(new.velocity**2, -1), 0.0)))
        nmax = jnp.max(jnp.where(fluid, new.number_density, 0.0)) / n0
        code = jnp.asarray(RUNNING, jnp.int32)
        for cond, k in ((nmax > limits.n_ratio_max, N_RANGE), (dt_courant < model.dt_min, DT_MIN),
                        (u_new > limits.velocity_max, U_BLOWUP), (pmax > limits.pressure_max, P_BLOWUP),
                        (~info.solve.converged, CG_FAIL), (~finite, NONFINITE)):
            code = jnp.where(cond, k, code)
        code = jnp.where((code == RUNNING) & (new.time >= t_target - eps_t), DONE, code)
        code = jnp.where(~valid & finite, REDO_SKIN, code)  # non-finite: diverged, not redone
        code = jnp.where(nbrs.overflow | info.overflow, REDO_OVERFLOW, code)
        it = info.solve.iterations
        nc = Carry(new, nbrs, code, c.steps + 1, c.cg_sum + it, jnp.maximum(c.cg_max, it),
                   jnp.maximum(c.p_absmax, pmax))
        row = dict(time=new.time, dt=dt, cg_iterations=it, cg_residual=info.solve.residual,
                   u_max=u_new, p_abs_max=pmax, n_ratio_max=nmax,
                   **{k: probes[k](new, n0) for k in names})
        return nc, row

    def body(params, c: Carry, t_target):
        def run(c):
            nc, row = one(params, c, t_target)
            return nc, (row, jnp.asarray(True))

        def skip(c):
            # shape-only evaluation of a row (no compute at run time)
            row = jax.tree_util.tree_map(
                jnp.zeros_like, jax.eval_shape(lambda c: one(params, c, t_target)[1], c))
            return c, (row, jnp.asarray(False))

        return jax.lax.cond(c.code == RUNNING, run, skip, c)

    @jax.jit
    def chunk(params, c: Carry, t_target):
        t_target = jnp.asarray(t_target, c.state.time.dtype)
        return jax.lax.scan(lambda c, _: body(params, c, t_target), c, None, length=length)

    return chunk


@dataclasses.dataclass
class Result:
    status: str            # completed | diverged | failed | interrupted
    reason: str
    state: State
    rows: Dict[str, np.ndarray]
    steps: int
    cg_iterations_mean: float
    cg_iterations_max: int
    max_abs_pressure: float
    wall_time_s: float
    compile_time_s: float
    reallocations: int
    run: "RunState" = None  # where the run stopped (a checkpoint of an interrupted run)


@dataclasses.dataclass
class RunState:
    """Everything needed to continue a run exactly: the scan carry (state, neighbour list,
    counters), the probe rows so far, the index of the next stop time, and the counters."""

    carry: Carry
    rows: list
    next_stop: int
    reallocations: int = 0
    wall_time_s: float = 0.0
    compile_time_s: float = 0.0
    aux: dict = None   # the coupled driver's gas and inflow states ({name: {field: array}})


def stop_times(t_end, output_times=()):
    """The times the steps land on exactly: the output times in (0, t_end), then t_end."""
    ts = sorted(float(t) for t in output_times if 0.0 < float(t) < t_end * (1 - 1e-12))
    return ts + [float(t_end)]


def simulate(model: Model, params, state: State, limits: Limits, probes, chunk_length=50,
             skin=None, capacity_factor=1.5, progress: Optional[Callable] = None, backend="hash",
             max_reallocations=20, output_times=(), on_output: Optional[Callable] = None,
             after_chunk: Optional[Callable] = None, resume: Optional[RunState] = None) -> Result:
    """Run to ``limits.t_end`` or until the divergence detector stops the run.

    ``output_times``: times in (0, t_end) the steps land on exactly; ``on_output(state, k)`` is
    called there and at t_end (k counts the stops).  ``progress(carry, rows)`` is called after
    every accepted chunk with that chunk's rows; ``after_chunk(run: RunState)`` too, and a true
    return value stops the run as ``interrupted`` (checkpoints, SIGTERM).  ``resume`` continues
    a RunState (e.g. from a checkpoint) exactly where it stopped."""
    stops = stop_times(limits.t_end, output_times)
    if resume is None:
        skin = 0.5 * model.spacing if skin is None else skin
        nbrs = neighbors.allocate(state.position, state.active, model.r_search, skin,
                                  capacity_factor, backend=backend)
        run = RunState(init_carry(state, nbrs), [], 0)
    else:
        run = dataclasses.replace(resume, rows=list(resume.rows))
    chunk = make_chunk(model, limits, probes, chunk_length)
    t0 = _time.perf_counter()
    compile_time = 0.0
    compiled = {}
    carry = run.carry
    reallocs = run.reallocations

    def finish(status, reason, carry):
        r = RunState(carry, run.rows, run.next_stop, reallocs,
                     run.wall_time_s + _time.perf_counter() - t0 - compile_time,
                     run.compile_time_s + compile_time)
        return _result(status, reason, r)

    while True:
        key = (carry.nbrs.capacity, carry.nbrs.bucket_capacity, carry.nbrs.skin,
               carry.nbrs.tight_capacity, carry.nbrs.box_size, id(carry.nbrs.md.update_fn)
               if carry.nbrs.md is not None else None)
        t_stop = jnp.asarray(stops[run.next_stop], carry.state.time.dtype)
        if key not in compiled:  # ahead-of-time compile, so compile time is measured apart
            tc = _time.perf_counter()
            compiled[key] = chunk.lower(params, carry, t_stop).compile()
            compile_time += _time.perf_counter() - tc
        new, (out, ran) = compiled[key](params, carry, t_stop)
        code = int(new.code)
        if code in (REDO_OVERFLOW, REDO_SKIN):
            reallocs += 1
            if reallocs > max_reallocations:
                return finish("failed", "neighbour list kept overflowing", carry)
            s = carry.state
            if code == REDO_OVERFLOW:
                # the list's own capacities, or else the per-step compacted list's
                nb = neighbors.grow(new.nbrs, s.position, s.active,
                                    tight=not bool(new.nbrs.overflow))
            else:
                nb = neighbors.allocate(s.position, s.active, model.r_search,
                                        1.5 * carry.nbrs.skin, capacity_factor, backend=backend)
            carry = dataclasses.replace(carry, nbrs=nb)
            continue
        ran = np.asarray(ran)
        run.rows.append({k: np.asarray(v)[ran] for k, v in out.items()})
        carry = new
        if progress is not None:
            progress(carry, run.rows[-1])
        if code == DONE:
            if on_output is not None:
                on_output(carry.state, run.next_stop)
            if run.next_stop == len(stops) - 1:
                return finish("completed", "", carry)
            run.next_stop += 1
            carry = dataclasses.replace(carry, code=jnp.asarray(RUNNING, jnp.int32))
        elif code != RUNNING:
            return finish("diverged", REASONS[code], carry)
        if after_chunk is not None:
            snapshot = RunState(carry, run.rows, run.next_stop, reallocs,
                                run.wall_time_s + _time.perf_counter() - t0 - compile_time,
                                run.compile_time_s + compile_time)
            if after_chunk(snapshot):
                return finish("interrupted", "stopped on request (checkpoint written)", carry)


def _result(status, reason, run: RunState):
    rows, carry = run.rows, run.carry
    merged = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]} if rows else {}
    steps = int(carry.steps)
    return Result(
        status=status, reason=reason, state=carry.state, rows=merged, steps=steps,
        cg_iterations_mean=float(carry.cg_sum) / max(steps, 1), cg_iterations_max=int(carry.cg_max),
        max_abs_pressure=float(carry.p_absmax), wall_time_s=run.wall_time_s,
        compile_time_s=run.compile_time_s, reallocations=run.reallocations, run=run)
