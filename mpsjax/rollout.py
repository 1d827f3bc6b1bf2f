"""A differentiable rollout: N steps of a built scene on a fixed time-step schedule.

``make_rollout(model, probes, chunk)`` returns ``rollout(params, carry, dts) -> (carry, rows)``:
a ``lax.scan`` over chunks of ``chunk`` steps, each chunk under ``jax.checkpoint`` (remat: the
neighbour indices are kept as residuals, everything else is recomputed), so the reverse pass
stores one carry per chunk plus one chunk's residuals: memory ~ (N/chunk + chunk) states,
O(sqrt N) for chunk ~ sqrt N, instead of O(N).

Derivatives (docs/gradients.md):
  * neighbour indices are constants: the list is updated on ``stop_gradient`` positions;
  * the pressure solve is differentiated implicitly (mpsjax.pressure: custom_linear_solve, the
    backward pass is one more CG solve);
  * dt is an input, not a function of the state: the schedule ``dts`` is fixed (in calibration
    it is the Courant schedule of a forward run at the config's own parameter values), so the
    rolled-out loss is a smooth function of the parameters and central finite differences of it
    agree with ``jax.grad``.
Overflow of the neighbour list (or r* leaving the skin) is never used silently: the carry flags
it, and ``run_checked`` re-allocates a larger list outside jit and redoes the whole rollout.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from . import neighbors
from . import operators as op
from .model import Model
from .state import FLUID, State
from .step import make_step


class RolloutError(RuntimeError):
    """A rollout that cannot be used: unconverged pressure solve, non-finite values, or a
    neighbour list that kept overflowing."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RolloutCarry:
    state: State
    nbrs: neighbors.NeighborList
    overflow: jax.Array      # () bool: a neighbour list (skin or compacted) overflowed
    outside_skin: jax.Array  # () bool: r* left the skin of the list
    unconverged: jax.Array   # () int32: steps whose pressure solve did not converge
    nonfinite: jax.Array     # () bool: a non-finite position, velocity or pressure appeared
    first_bad: jax.Array     # () int32: first step (0-based) with a problem, -1 if none
    steps: jax.Array         # () int32


def init_carry(state: State, nbrs: neighbors.NeighborList) -> RolloutCarry:
    z = jnp.asarray(0, jnp.int32)
    f = jnp.asarray(False)
    return RolloutCarry(state, nbrs, f, f, z, f, jnp.asarray(-1, jnp.int32), z)


def _fluid_speed(state: State):
    fluid = state.active & (state.kind == FLUID)
    return jnp.sqrt(jnp.max(jnp.where(fluid, jnp.sum(state.velocity**2, -1), 0.0)))


def make_rollout(model: Model, probes: Dict[str, Callable], chunk: int, diagnostics=False):
    """``rollout(params, carry, dts) -> (carry, rows)``; rows[name] has one entry per step
    (``time``, the probes, ``cg_iterations``, ``u_max``; with ``diagnostics`` also
    ``r_min_fluid``: the smallest fluid-fluid pair distance at r^n, and ``ac_pairs``: the number
    of approaching fluid pairs closer than ``ac_distance_ratio`` l0, i.e. where eqs. 17-18 act)."""
    step = make_step(model)
    names = tuple(probes)
    n0 = model.lc_n.n0
    chunk = int(chunk)
    if chunk < 1:
        raise ValueError(f"chunk: must be >= 1, got {chunk}")

    def one(params, c: RolloutCarry, dt):
        s = c.state
        act = s.active
        x_const = jax.lax.stop_gradient(s.position)
        # room for r* = r^n + dt u* (as integrate.make_chunk); the list's indices are constants
        nbrs = neighbors.update(c.nbrs, x_const, act, velocity=s.velocity, dt=dt)
        # named: the remat policy keeps the indices, so the backward pass does not rebuild lists
        nbrs = dataclasses.replace(nbrs, idx=checkpoint_name(nbrs.idx, "neighbour_idx"))
        new, info = step(params, s, nbrs.idx, dt, nbrs.tight_capacity)
        valid = neighbors.still_valid(nbrs, jax.lax.stop_gradient(info.position_star), act)
        finite = (jnp.all(jnp.isfinite(new.position)) & jnp.all(jnp.isfinite(new.velocity))
                  & jnp.all(jnp.isfinite(new.pressure)))
        over = nbrs.overflow | info.overflow
        bad = over | ~valid | ~finite | ~info.solve.converged
        nc = RolloutCarry(
            state=new, nbrs=nbrs, overflow=c.overflow | over,
            outside_skin=c.outside_skin | ~valid,
            unconverged=c.unconverged + (~info.solve.converged).astype(jnp.int32),
            nonfinite=c.nonfinite | ~finite,
            first_bad=jnp.where((c.first_bad < 0) & bad, c.steps, c.first_bad),
            steps=c.steps + 1)
        row = dict(time=new.time, cg_iterations=info.solve.iterations, u_max=_fluid_speed(new),
                   **{k: probes[k](new, n0) for k in names})
        if diagnostics:
            p0 = op.pairs(x_const, nbrs.idx, act, model.far)
            fluid = s.active & (s.kind == FLUID)
            ff = p0.valid & fluid[:, None] & fluid[p0.j]
            row["r_min_fluid"] = jnp.min(jnp.where(ff, p0.r, jnp.inf))
            uij = op.gather(s.velocity, p0) - s.velocity[:, None, :]
            vn = jnp.sum(uij * p0.rij, -1)
            close = ff & (p0.r < model.ac_distance_ratio * model.spacing) & (vn < 0)
            row["ac_pairs"] = jnp.sum(close) // 2
        return nc, row

    def run_chunk(params, c, dts):
        return jax.lax.scan(lambda c, dt: one(params, c, dt), c, dts)

    # remat: the backward pass recomputes the chunk from its start, except the neighbour indices
    # (saved: small integers; measured ~2x faster gradients, docs/gradients.md)
    run_chunk = jax.checkpoint(run_chunk,
                               policy=jax.checkpoint_policies.save_only_these_names(
                                   "neighbour_idx", "pressure", "pressure_info"))

    def rollout(params, carry: RolloutCarry, dts):
        n = dts.shape[0]
        k, r = divmod(n, chunk)
        parts = []
        if k:
            carry, rows = jax.lax.scan(lambda c, d: run_chunk(params, c, d), carry,
                                       dts[: k * chunk].reshape(k, chunk))
            parts.append(jax.tree_util.tree_map(lambda a: a.reshape(k * chunk, *a.shape[2:]), rows))
        if r:
            carry, rows = run_chunk(params, carry, dts[k * chunk:])
            parts.append(rows)
        rows = {name: jnp.concatenate([p[name] for p in parts]) for name in parts[0]}
        return carry, rows

    return rollout


def default_chunk(n_steps: int) -> int:
    """sqrt(N) steps per remat chunk: (N/chunk + chunk) stored states is then smallest."""
    return max(1, int(round(math.sqrt(n_steps))))


def run_checked(fn, nbrs: neighbors.NeighborList, position, active, r_search, capacity_factor,
                max_reallocations=20):
    """Call ``fn(nbrs) -> (out, final RolloutCarry)`` and redo it with a larger neighbour list
    (outside jit) while the rollout reports an overflow or r* outside the skin.  Raises
    RolloutError for an unconverged solve or non-finite values.  Returns (out, carry, nbrs)."""
    for _ in range(max_reallocations + 1):
        out, fin = fn(nbrs)
        if bool(fin.overflow):
            nbrs = neighbors.grow(fin.nbrs, position, active, tight=not bool(fin.nbrs.overflow))
            continue
        if bool(fin.outside_skin):
            nbrs = neighbors.allocate(position, active, r_search, 1.5 * nbrs.skin, capacity_factor,
                                      backend=nbrs.backend)
            continue
        check(fin)
        return out, fin, nbrs
    raise RolloutError(f"rollout: the neighbour list kept overflowing after {max_reallocations} "
                       "re-allocations")


def check(fin: RolloutCarry):
    """Raise RolloutError naming the first problem of a finished rollout (if any)."""
    k = int(fin.first_bad)
    if bool(fin.nonfinite):
        raise RolloutError(f"rollout: non-finite position, velocity or pressure (from step {k})")
    if int(fin.unconverged):
        raise RolloutError(f"rollout: {int(fin.unconverged)} pressure solves did not reach "
                           f"pressure.tolerance within pressure.max_iterations (first at step {k})")
