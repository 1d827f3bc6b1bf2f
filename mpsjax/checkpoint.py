"""Orbax checkpoints of a run: the scan carry (state, neighbour list, counters and the system's
``aux`` pytree, e.g. the jet's gas and inflow states), the probe rows so far and the bookkeeping
needed to continue exactly (``driver.RunState``).

A checkpoint is an orbax ``CheckpointManager`` step (orbax writes it under a temporary name and
commits it by rename, so a killed save leaves no readable half-checkpoint).  The neighbour
list's static sizes go into the JSON part, so the resumed run compiles the same program and
continues bit for bit.

A checkpoint carries a fingerprint (issue 17): the format version ``FORMAT``, the layout of
the arrays (``layout``: every state field's and aux leaf's shape and dtype) and the caller's
settings (``api``: the resolved config less the keys a resume may change).  ``restore`` with
the expected fingerprint refuses a checkpoint of another config or code with a one-line
``ConfigError`` naming what differs, and falls back from an unreadable (truncated, corrupted)
newest checkpoint to the previous one with a ``CheckpointWarning``.
"""
from __future__ import annotations

import dataclasses
import logging
import shutil
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors
from .driver import Carry, RunState
from .errors import CheckpointWarning, ConfigError
from .outdir import differing
from .state import State

FORMAT = 2          # 1: no fingerprint (before issue 17); 2: fingerprint in the JSON part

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


def layout(state: State, aux=None) -> dict:
    """{array: [shape, dtype]} of a state's fields and an aux pytree's leaves: what a restored
    checkpoint must match for the compiled program to take it."""
    out = {f"state.{f.name}": [list(np.shape(getattr(state, f.name))),
                               str(np.asarray(getattr(state, f.name)).dtype)]
           for f in dataclasses.fields(State)}
    for i, leaf in enumerate(jax.tree_util.tree_leaves(aux)):
        out[f"aux.leaf_{i:04d}"] = [list(np.shape(leaf)), str(np.asarray(leaf).dtype)]
    return out


def save(directory, run: RunState, extra: dict, keep=2, settings=None) -> int:
    """Save ``run`` (and the JSON-able ``extra``) as the checkpoint of its step count, with the
    fingerprint: ``FORMAT``, ``layout`` and the JSON-able ``settings`` it was run with."""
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
        "fingerprint": {"format": FORMAT, "layout": layout(c.state, c.aux), "settings": settings},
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


def restore(directory, step=None, aux=None, settings=None, like=None) -> tuple:
    """(RunState, extra) of the checkpoint ``step`` (default: the newest readable one):
    ``assemble(read(...))``."""
    return assemble(read(directory, step, settings), directory, aux, like)


def read(directory, step=None, settings=None, discard=False) -> dict:
    """The raw {arrays, meta} of the checkpoint ``step`` (default: the newest readable one; an
    unreadable newer one is skipped with a CheckpointWarning, and deleted with ``discard``, so
    that the resumed run can save that step again).  With ``settings``, a checkpoint of another
    format or other settings is a ConfigError (checked before anything is built)."""
    _silence_damaged(directory)
    mgr = _manager(directory)
    damaged = []
    try:
        steps = sorted(mgr.all_steps(), reverse=True) if step is None else [step]
        for k, s in enumerate(steps):
            try:
                r = _read(mgr, s)
                break
            except Exception as e:   # orbax/tensorstore raise many kinds on a damaged step
                _skip(directory, s, e, steps[k + 1] if k + 1 < len(steps) else None)
                damaged.append(s)
        else:
            raise ConfigError(f"--resume: no readable checkpoint in {directory}")
    finally:
        mgr.close()
    if settings is not None:
        check_fingerprint(r["meta"], directory, settings)
    for s in damaged if discard else ():
        shutil.rmtree(Path(directory) / str(s), ignore_errors=True)
    return r


def _skip(directory, step, err, fallback):
    """Warn (one line) about an unreadable checkpoint."""
    why = f"{type(err).__name__}: {str(err).splitlines()[0][:80]}" if str(err) else type(err).__name__
    more = f"falling back to checkpoint {fallback}" if fallback is not None else "none is older"
    warnings.warn(f"checkpoint {step} in {directory} is unreadable ({why}); {more}",
                  CheckpointWarning, stacklevel=3)


class _DamagedCheckpointNoise(logging.Filter):
    """Drops what orbax and its asyncio tasks log about one damaged checkpoint directory (absl
    parse errors; 'Task exception was never retrieved' with tracebacks, possibly only at exit):
    the one-line CheckpointWarning says it instead."""

    def __init__(self, directory):
        super().__init__()
        self.where = str(Path(directory).absolute())

    def filter(self, record):
        exc = record.exc_info[1] if record.exc_info else None
        return self.where not in record.getMessage() + (str(exc) if exc else "")


def _quiet_unraisable(unraisable, _hook=sys.unraisablehook):
    """An asyncio loop of a failed orbax read, closed before its callbacks ran: not reported."""
    exc = unraisable.exc_value
    if not (isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"):
        _hook(unraisable)


def _silence_damaged(directory):
    """Installed before a checkpoint in ``directory`` is read (it stays: orbax's failed tasks
    are reported when collected, maybe at exit); it drops only records naming ``directory``."""
    noise = _DamagedCheckpointNoise(directory)
    for name in ("absl", "asyncio"):
        log = logging.getLogger(name)
        if not any(getattr(f, "where", None) == noise.where for f in log.filters):
            log.addFilter(noise)
    sys.unraisablehook = _quiet_unraisable


def assemble(raw, directory, aux=None, like=None) -> tuple:
    """(RunState, extra) of a ``read`` checkpoint.  ``aux``: a template of the system's aux
    pytree (``driver.System.initial``), None for the plain MPS system; ``like``: the built
    initial State, whose layout (with ``aux``'s) the checkpoint must have (else ConfigError)."""
    a, meta = raw["arrays"], raw["meta"]
    if like is not None:
        check_fingerprint(meta, directory, None, like, aux)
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


def _read(mgr, step):
    """The raw {arrays, meta} of one step; raises whatever orbax raises on a damaged one."""
    ocp = _ocp()
    r = mgr.restore(step, args=ocp.args.Composite(arrays=ocp.args.StandardRestore(),
                                                  meta=ocp.args.JsonRestore()))
    jax.block_until_ready(r["arrays"])
    return r


def check_fingerprint(meta, directory, settings, like=None, aux=None):
    """ConfigError (one line, naming what differs) unless the checkpoint's fingerprint has this
    FORMAT, these ``settings`` and the layout of ``like`` (a State) and ``aux`` (each checked
    when given)."""
    fp = meta.get("fingerprint") or {"format": 1}
    where = f"--resume: the checkpoint in {directory}"
    if fp.get("format") != FORMAT:
        raise ConfigError(f"{where} has format {fp.get('format')}, this mpsjax reads format "
                          f"{FORMAT}; start a new run")
    if settings is not None and fp.get("settings") != settings:
        raise ConfigError(f"{where} was written with other settings than config.yaml: "
                          f"{differing(fp.get('settings') or {}, settings)}")
    if like is not None and fp.get("layout") != layout(like, aux):
        raise ConfigError(f"{where} holds arrays of another layout: "
                          f"{differing(fp.get('layout') or {}, layout(like, aux))}")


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
