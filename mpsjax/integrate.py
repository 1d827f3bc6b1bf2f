"""Time integration of the MPS particles alone: ``mpsjax.driver`` with ``driver.mps_system`` and
the Courant rule (kept for scripts that call ``integrate.simulate`` directly; the driver's
names are re-exported)."""
from __future__ import annotations

from . import driver
from .driver import (CG_FAIL, DONE, DT_MIN, N_RANGE, NONFINITE, P_BLOWUP, REASONS,  # noqa: F401
                     REDO_OVERFLOW, REDO_SKIN, RUNNING, U_BLOWUP, Carry, Limits, Result,
                     RunState, init_carry, stop_times)
from .model import Model
from .state import State


def simulate(model: Model, params, state: State, limits: Limits, probes, **kw) -> Result:
    """Run the MPS step of ``model`` to ``limits.t_end`` (``driver.simulate``'s keywords:
    chunk_length, skin, capacity_factor, backend, max_reallocations, output_times, resume,
    progress, on_output, after_chunk)."""
    return driver.simulate(driver.mps_system(model, probes), driver.courant_rule(model), params,
                           state, limits, **kw)
