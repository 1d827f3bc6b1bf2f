"""MPS weight functions w(r), dw/dr, d2w/dr2 for the original (eq. 3) and B-spline (eq. 16) kernels.

Both are written without their normalising constants: every MPS operator divides by the
reference number density n0 computed with the same kernel, so the constants cancel
(see docs/method_notes.md).  All functions are finite for r -> 0 except where the kernel itself
is singular (OK); OK is regularised below ``r_min`` so coincident particles never give inf/NaN.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Kernel:
    """A radial MPS kernel: ``w(r, re)``, ``dw(r, re)`` = dw/dr, ``d2w(r, re)`` = d2w/dr2."""

    name: str
    w: Callable
    dw: Callable
    d2w: Callable


# Coincident particles: the original kernel is singular at r = 0.  We evaluate it at
# max(r, R_MIN_RATIO * re) so a collapse gives a large but finite weight (documented).
R_MIN_RATIO = 1e-3


def _inside(r, re):
    return r < re


def _ok_r(r, re):
    return jnp.maximum(r, R_MIN_RATIO * re)


def _ok_w(r, re):
    """Eq. 3: w = re/r - 1 for r < re."""
    rr = _ok_r(r, re)
    return jnp.where(_inside(r, re), re / rr - 1.0, 0.0)


def _ok_dw(r, re):
    """d/dr of eq. 3: -re/r^2."""
    rr = _ok_r(r, re)
    return jnp.where(_inside(r, re), -re / rr**2, 0.0)


def _ok_d2w(r, re):
    """d2/dr2 of eq. 3: 2 re/r^3."""
    rr = _ok_r(r, re)
    return jnp.where(_inside(r, re), 2.0 * re / rr**3, 0.0)


def _bk_w(r, re):
    """Eq. 16 divided by 8/(pi re^3): 1 - 6q^2 + 6q^3 (q < 1/2), 2(1 - q)^3 (1/2 <= q < 1)."""
    q = r / re
    inner = 1.0 - 6.0 * q**2 + 6.0 * q**3
    outer = 2.0 * (1.0 - q) ** 3
    return jnp.where(q < 0.5, inner, jnp.where(q < 1.0, outer, 0.0))


def _bk_dw(r, re):
    """d/dr of eq. 16 (normalised): (-12q + 18q^2)/re, -6(1 - q)^2/re."""
    q = r / re
    inner = (-12.0 * q + 18.0 * q**2) / re
    outer = -6.0 * (1.0 - q) ** 2 / re
    return jnp.where(q < 0.5, inner, jnp.where(q < 1.0, outer, 0.0))


def _bk_d2w(r, re):
    """d2/dr2 of eq. 16 (normalised): (-12 + 36q)/re^2, 12(1 - q)/re^2."""
    q = r / re
    inner = (-12.0 + 36.0 * q) / re**2
    outer = 12.0 * (1.0 - q) / re**2
    return jnp.where(q < 0.5, inner, jnp.where(q < 1.0, outer, 0.0))


ORIGINAL = Kernel("OK", _ok_w, _ok_dw, _ok_d2w)
BSPLINE = Kernel("BK", _bk_w, _bk_dw, _bk_d2w)
KERNELS = {"OK": ORIGINAL, "BK": BSPLINE}
