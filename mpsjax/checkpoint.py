"""Orbax checkpoints of a run: the scan carry (state, neighbour list, counters and the system's
``aux`` pytree, e.g. the jet's gas and inflow states), the probe rows so far and the bookkeeping
needed to continue exactly (``driver.RunState``).

A checkpoint is an orbax ``CheckpointManager`` step (orbax writes it under a temporary name and
commits it by rename, so a killed save leaves no readable half-checkpoint).  The neighbour
list's static sizes go into the JSON part, so the resumed run compiles the same program and
continues bit for bit.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors
from .driver import Carry, RunState
from .state import State

_NB_STATIC = ("cutoff", "skin", "capacity", "bucket_capacity", "table_size", "tight_capacity",
              "box_size", "factor", "backend")
_NB_ARRAYS = ("idx", "reference", "overflow", "rebuilds", "max_count", "max_bucket", "origin")
_COUNTERS = ("code", "steps", "cg_sum", "cg_max", "p_absmax")


def _ocp():
    try:
        import orbax.checkpoint as ocp
    except ImportError:  # pragma: no cover - depends on the install
        raise RuntimeError("checkpoints need orbax-checkpoint (pip install 'mpsjax[io]'); "
                           "or set checkpoint.every_steps=0 and checkpoint.every_minutes=0") from None
    return ocp


def _manager(directory, keep=2):
    ocp = _ocp()
    return ocp.CheckpointManager(Path(directory).absolute(),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=keep))


def save(directory, run: RunState, extra: dict, keep=2) -> int:
    """Save ``run`` (and the JSON-able ``extra``) as the checkpoint of its step count."""
    ocp = _ocp()
    c = run.carry
    if c.nbrs.backend != "hash":
        raise RuntimeError("checkpoints support neighbors.backend=hash only")
    arrays = {
        "state": {f.name: getattr(c.state, f.name) for f in dataclasses.fields(State)},
        "nbrs": {k: getattr(c.nbrs, k) for k in _NB_ARRAYS},
        "counters": {k: getattr(c, k) for k in _COUNTERS},
    }
    if run.rows:
        arrays["rows"] = {k: np.concatenate([r[k] for r in run.rows]) for k in run.rows[0]}
    if c.aux is not None:   # the system's aux pytree, by leaf order (restored into a template)
        arrays["aux"] = {f"leaf_{i:04d}": v for i, v in enumerate(jax.tree_util.tree_leaves(c.aux))}
    meta = {
        "next_stop": run.next_stop, "reallocations": run.reallocations,
        "wall_time_s": run.wall_time_s, "compile_time_s": run.compile_time_s,
        "nbrs_static": {k: getattr(c.nbrs, k) for k in _NB_STATIC},
        "extra": extra,
    }
    step = int(c.steps)
    mgr = _manager(directory, keep)
    try:
        mgr.save(step, args=ocp.args.Composite(arrays=ocp.args.StandardSave(arrays),
                                               meta=ocp.args.JsonSave(meta)), force=True)
        mgr.wait_until_finished()
    finally:
        mgr.close()
    return step


def latest_step(directory):
    """The step of the newest complete checkpoint in ``directory``, or None."""
    if not Path(directory).is_dir():
        return None
    mgr = _manager(directory)
    try:
        return mgr.latest_step()
    finally:
        mgr.close()


def restore(directory, step=None, aux=None) -> tuple:
    """(RunState, extra) of the checkpoint ``step`` (default: the newest).  ``aux``: a template
    of the system's aux pytree (``driver.System.initial``), None for the plain MPS system."""
    ocp = _ocp()
    mgr = _manager(directory)
    try:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {directory}")
        r = mgr.restore(step, args=ocp.args.Composite(arrays=ocp.args.StandardRestore(),
                                                      meta=ocp.args.JsonRestore()))
    finally:
        mgr.close()
    a, meta = r["arrays"], r["meta"]
    state = State(**{k: jnp.asarray(v) for k, v in a["state"].items()})
    st = dict(meta["nbrs_static"])
    st["box_size"] = tuple(st["box_size"]) if st["box_size"] is not None else None
    nbrs = neighbors.NeighborList(**{k: jnp.asarray(a["nbrs"][k]) for k in _NB_ARRAYS}, md=None, **st)
    carry = Carry(state=state, nbrs=nbrs, **{k: jnp.asarray(a["counters"][k]) for k in _COUNTERS},
                  aux=_restore_aux(a.get("aux"), aux, directory))
    rows = [{k: np.asarray(v) for k, v in a["rows"].items()}] if "rows" in a else []
    run = RunState(carry, rows, int(meta["next_stop"]), int(meta["reallocations"]),
                   float(meta["wall_time_s"]), float(meta["compile_time_s"]))
    return run, meta["extra"]


def _restore_aux(saved, template, directory):
    """The aux pytree: the saved leaves in the template's structure."""
    n_saved = 0 if saved is None else len(saved)
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if n_saved != len(leaves):
        raise ValueError(f"resume: the checkpoint in {directory} holds {n_saved} aux arrays, the "
                         f"scene's system {len(leaves)} (a checkpoint of another scene?)")
    if template is None:
        return None
    return jax.tree_util.tree_unflatten(
        treedef, [jnp.asarray(saved[f"leaf_{i:04d}"], l.dtype) for i, l in enumerate(leaves)])
