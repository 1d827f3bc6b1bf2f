"""Comparison metrics: MPS results against VOF references and exact solutions.

Pure functions of arrays.  ``pressure_history_error`` is written with jnp so it can sit inside a
jax loss (differentiable with respect to the MPS series); the geometric ones use numpy.
"""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from .references import elliptical_drop, swirl_initial_pressure
from .state import B_SURFACE, FLUID


def _window(t_ref, window):
    t_ref = np.asarray(t_ref)
    lo, hi = (float(t_ref[0]), float(t_ref[-1])) if window is None else map(float, window)
    if not lo <= hi:
        raise ValueError(f"window: start {lo} is after end {hi}")
    if lo < t_ref[0] - 1e-12 or hi > t_ref[-1] + 1e-12:
        raise ValueError(f"window: [{lo}, {hi}] is outside the reference's times "
                         f"[{t_ref[0]:g}, {t_ref[-1]:g}]")
    return lo, hi


def pressure_history_error(t, p, t_ref, p_ref, window=None):
    """Relative L2 error of a pressure history over a time window:
    sqrt( sum_k (p_k - p_ref(t_k))^2 / sum_k p_ref(t_k)^2 ) over the samples t_k in the window,
    p_ref linearly interpolated to t_k.  ``t``, ``t_ref``, ``p_ref`` are data (numpy); ``p`` may
    be a traced jax array (the error is differentiable in p).  ``window`` = (t0, t1), default the
    reference's time range; it must lie within the reference."""
    t_ref = np.asarray(t_ref, float)
    if t_ref.ndim != 1 or np.any(np.diff(t_ref) <= 0):
        raise ValueError("t_ref: reference times must be a 1-D strictly increasing array")
    lo, hi = _window(t_ref, window)
    t = np.asarray(t, float)
    mask = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    if not mask.any():
        raise ValueError(f"window: no samples of the series in [{lo:g}, {hi:g}]")
    pr = np.interp(t, t_ref, np.asarray(p_ref, float))
    w = jnp.asarray(mask, jnp.asarray(p).dtype)
    den = float(np.sum(mask * pr**2))
    if den == 0.0:
        raise ValueError("p_ref: the reference is zero over the window (relative error undefined)")
    return jnp.sqrt(jnp.sum(w * (jnp.asarray(p) - pr) ** 2) / den)


def surface_particles(state):
    """Positions (numpy) of the active fluid particles flagged free surface (B = 0)."""
    pos = np.asarray(state.position)
    m = np.asarray(state.active) & (np.asarray(state.kind) == FLUID) & (np.asarray(state.flag) == B_SURFACE)
    return pos[m]


def _segments(ref, link):
    """Segments joining reference points closer than ``link``: a piecewise-linear surface through
    an unordered point sample (a 2D curve exactly where the sample is dense)."""
    i, j = [], []
    for k in range(0, len(ref), 2048):
        d = np.linalg.norm(ref[k:k + 2048, None, :] - ref[None, :, :], axis=-1)
        a, b = np.nonzero((d > 0) & (d < link))
        keep = a + k < b
        i.append(a[keep] + k)
        j.append(b[keep])
    i, j = np.concatenate(i), np.concatenate(j)
    return ref[i], ref[j]


def surface_distances(points, contour, link=None):
    """Distance [m] of each of ``points`` ((N, d), e.g. MPS free-surface particles) to the
    reference surface ``contour`` ((M, d) points).  With ``link`` (e.g. 1.5 x the VOF cell size),
    the distance is to the segments joining reference points closer than ``link`` (removes the
    point-sampling bias of up to half the point spacing); without it, to the nearest point."""
    points = np.asarray(points, float)
    ref = np.asarray(contour, float)
    if points.ndim != 2 or ref.ndim != 2 or points.shape[1] != ref.shape[1]:
        raise ValueError(f"points {points.shape} and contour {ref.shape} must be (N, d) and (M, d)")
    if len(points) == 0 or len(ref) == 0:
        raise ValueError("surface_distance: no points or no contour points")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(ref))):
        raise ValueError("surface_distance: non-finite positions")
    dist = np.empty(len(points))
    a = b = None
    if link is not None:
        a, b = _segments(ref, link)
    for k in range(0, len(points), 512):
        p = points[k:k + 512]
        dmin = np.min(np.linalg.norm(p[:, None, :] - ref[None], axis=-1), axis=1)
        if a is not None and len(a):
            ab = b - a                                          # distance to segment a + s (b - a)
            s = np.clip(np.einsum("nsd,sd->ns", p[:, None, :] - a[None], ab) / np.sum(ab * ab, 1), 0, 1)
            dseg = np.linalg.norm(p[:, None, :] - (a[None] + s[..., None] * ab[None]), axis=-1)
            dmin = np.minimum(dmin, dseg.min(1))
        dist[k:k + 512] = dmin
    return dist


def surface_distance(points, contour, l0, link=None):
    """Free-surface shape error: (mean, max) of ``surface_distances`` in units of l0."""
    dist = surface_distances(points, contour, link)
    return float(dist.mean() / l0), float(dist.max() / l0)


# --- exact-solution errors -----------------------------------------------------------------

def hydrostatic_error(p_bottom, density, gravity, depth):
    """Relative error of a bottom pressure against rho g H (paper sec. 4.1.3)."""
    exact = density * gravity * depth
    return float(abs(float(np.asarray(p_bottom)) - exact) / exact)


def swirl_initial_pressure_error(position, pressure, length, omega, density, mask=None):
    """Relative L2 error of an initial swirl pressure field against the exact solution of
    lap p = 2 rho omega^2, p = 0 on the square (references.swirl_initial_pressure)."""
    x = np.asarray(position, float)
    p = np.asarray(pressure, float)
    if mask is not None:
        x, p = x[np.asarray(mask)], p[np.asarray(mask)]
    pe = swirl_initial_pressure(x[:, 0], x[:, 1], length, omega, density)
    return float(np.sqrt(np.sum((p - pe) ** 2) / np.sum(pe**2)))


def elliptical_drop_error(t, semi_major, semi_minor, radius=1.0, strain_rate=100.0):
    """Relative errors (a, b) of the drop's semi-axes against Monaghan's (1994) ODE solution
    (references.elliptical_drop)."""
    a, b = elliptical_drop(float(t), radius, strain_rate)
    return abs(float(semi_major) - a) / a, abs(float(semi_minor) - b) / b


def oscillation(t, y, hysteresis=0.2):
    """(period, amplitudes) of a (damped) oscillation y(t) about its median: the crossings of
    y - median(y) (linear interpolation between samples; a crossing counts only after y has
    been beyond +-hysteresis x the first swing since the previous one, so sampling noise near
    zero does not add crossings); period = 2 x the mean time between successive crossings;
    amplitudes = max |y - median| over each half cycle (from the start to the first crossing,
    then between crossings, then to the end).  Needs at least two crossings."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    z = y - np.median(y)
    h = hysteresis * np.max(np.abs(z[: max(len(z) // 4, 1)]))
    crossings, armed, side = [], False, (1.0 if z[0] >= 0 else -1.0)
    for k in range(1, len(z)):
        armed = armed or side * z[k - 1] > h
        if armed and side * z[k] <= 0 < side * z[k - 1]:
            crossings.append(t[k - 1] + (t[k] - t[k - 1]) * z[k - 1] / (z[k - 1] - z[k]))
            armed, side = False, -side
    if len(crossings) < 2:
        raise ValueError(f"oscillation: {len(crossings)} crossing(s) of the median, need >= 2")
    edges = [t[0], *crossings, t[-1]]
    amps = [np.max(np.abs(z[(t >= a) & (t <= b)])) for a, b in zip(edges[:-1], edges[1:])]
    return 2 * float(np.mean(np.diff(crossings))), np.asarray(amps)
