"""The probe row: one per step, the solver's diagnostics and the scene's probes.

``Row`` is what the jitted chunk body emits (a pytree; the scan stacks it along a step axis);
``columns`` is the one definition of the column order of probes.csv, ``Result.rows`` and the
plots: time, the scene's probes, then ``DIAGNOSTICS``.
"""
from __future__ import annotations

import dataclasses
from typing import Dict

import jax
import numpy as np

DIAGNOSTICS = ("dt", "cg_iterations", "cg_residual", "u_max", "p_abs_max", "n_ratio_max")


def columns(probe_names) -> tuple:
    """The column order of a run's rows: time, the probes (scene order), the diagnostics."""
    return ("time", *probe_names, *DIAGNOSTICS)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Row:
    """One step's row (or, stacked by a scan, a chunk of them).  ``probes``: the scene's probes
    and any extra diagnostics, {name: value}."""

    time: jax.Array
    dt: jax.Array
    cg_iterations: jax.Array
    cg_residual: jax.Array
    u_max: jax.Array
    p_abs_max: jax.Array
    n_ratio_max: jax.Array
    probes: Dict[str, jax.Array]

    def as_dict(self) -> dict:
        """{column: value}: time, probes, diagnostics (``columns``)."""
        out = {"time": self.time, **self.probes}
        out.update((k, getattr(self, k)) for k in DIAGNOSTICS)
        return out


def merge(chunks) -> Dict[str, np.ndarray]:
    """Concatenate a list of {column: array} chunks along the step axis."""
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]} if chunks else {}
