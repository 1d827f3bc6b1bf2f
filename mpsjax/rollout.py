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
from typing import Callable, Dict, Union

import jax
import jax.numpy as jnp

from . import driver
from . import neighbors
from . import operators as op
from .driver import Carry as RolloutCarry, init_carry  # noqa: F401  (the rollout's carry)
from .effects import ac_switch
from .errors import RolloutError
from .model import Model
from .state import FLUID


def approach_diagnostics(model: Model):
    """``f(state, nbrs) -> {r_min_fluid, ac_pairs}`` at r^n: the smallest fluid-fluid pair
    distance, and the number of approaching fluid pairs closer than ``ac_distance_ratio`` l0,
    i.e. where eqs. 17-18 act."""
    def f(s, nbrs):
        x = jax.lax.stop_gradient(s.position)
        p0 = op.pairs(x, nbrs.idx, s.active, model.far)
        fluid = s.active & (s.kind == FLUID)
        ff = p0.valid & fluid[:, None] & fluid[p0.j]
        uij = op.gather(s.velocity, p0) - s.velocity[:, None, :]
        close = ff & ac_switch(model, p0, jnp.sum(uij * p0.rij, -1))
        return {"r_min_fluid": jnp.min(jnp.where(ff, p0.r, jnp.inf)),
                "ac_pairs": jnp.sum(close) // 2}
    return f


def make_rollout(system: Union[Model, driver.System], probes: Dict[str, Callable], chunk: int,
                 diagnostics=False):
    """``rollout(params, carry, dts) -> (carry, rows)``; rows[name] has one entry per step
    (``mpsjax.rows.columns``: time, the probes, the diagnostics; with ``diagnostics`` also
    ``approach_diagnostics``).  ``system``: a ``driver.System`` (e.g. the coupled jet's,
    ``coupling.coupled_system``; its carry from ``init_carry(state, nbrs, aux)``) or a Model
    (the MPS particles alone, ``driver.mps_system(model, probes)``).  Every step is
    ``driver.make_body``'s, without the detector's limits; the carry's code keeps the first
    problem (an overflow, r* outside the skin, an unconverged solve, non-finite values, the
    system's own codes) and ``run_checked`` acts on it."""
    chunk = int(chunk)
    if chunk < 1:
        raise ValueError(f"chunk: must be >= 1, got {chunk}")
    if isinstance(system, Model):
        system = driver.mps_system(system, probes)
    one = driver.make_body(system, driver.NO_LIMITS,
                           approach_diagnostics(system.model) if diagnostics else None)

    def step(params, c, dt):
        nc, row = one(params, c, dt, jnp.inf, jnp.inf)
        code = jnp.where(c.code == driver.RUNNING, nc.code, c.code)   # the first problem sticks
        return dataclasses.replace(nc, code=code), row

    def run_chunk(params, c, dts):
        return jax.lax.scan(lambda c, dt: step(params, c, dt), c, dts)

    # remat: the backward pass recomputes the chunk from its start, except the neighbour indices
    # (saved: small integers; measured ~2x faster gradients, docs/gradients.md)
    run_chunk = jax.checkpoint(run_chunk,
                               policy=jax.checkpoint_policies.save_only_these_names(
                                   "neighbour_idx", "pressure", "pressure_info"))

    def rollout(params, carry, dts):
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
        rows = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *parts)
        return carry, rows.as_dict()

    return rollout


def default_chunk(n_steps: int) -> int:
    """sqrt(N) steps per remat chunk: (N/chunk + chunk) stored states is then smallest."""
    return max(1, int(round(math.sqrt(n_steps))))


def run_checked(fn, nbrs: neighbors.NeighborList, position, active, r_search, capacity_factor,
                max_reallocations=20):
    """Call ``fn(nbrs) -> (out, final carry)`` and redo it with a larger neighbour list
    (``driver.regrow``, outside jit) while the rollout reports an overflow or r* outside the
    skin.  Raises RolloutError for an unconverged solve or non-finite values.  Returns (out,
    carry, nbrs)."""
    grow = driver.regrow(r_search, capacity_factor)
    for _ in range(max_reallocations + 1):
        out, fin = fn(nbrs)
        if int(fin.code) in driver.REDO:
            nbrs = grow(init_carry(_start(position, active, fin), nbrs), fin).nbrs
            continue
        check(fin)
        return out, fin, nbrs
    raise RolloutError(f"rollout: the neighbour list kept overflowing after {max_reallocations} "
                       "re-allocations")


def _start(position, active, fin):
    """A stand-in for the initial state (only its position and active mask are used)."""
    return dataclasses.replace(fin.state, position=position, active=active)


def check(fin: RolloutCarry):
    """Raise RolloutError naming the first problem of a finished rollout (if any)."""
    code = int(fin.code)
    if code not in (driver.RUNNING, driver.DONE):
        raise RolloutError(f"rollout: {driver.REASONS.get(code, f'code {code}')}")
