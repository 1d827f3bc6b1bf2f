"""Matplotlib helpers for notebooks and run outputs: probe histories and particle scatter plots."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .io import save_figure
from .rows import DIAGNOSTICS as _DIAGNOSTICS


def read_probes(path) -> dict:
    """probes.csv (or a run folder holding it) as {column: array}."""
    path = Path(path)
    if path.is_dir():
        path = path / "probes.csv"
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]} if rows else {}


def preload_matplotlib():
    """Import matplotlib with the Agg backend and pyplot, as ``plot_probes(rows, path)`` does
    first (``mpsjax run`` calls it in its background writer while the loop computes)."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot  # noqa: F401


def plot_probes(rows, path=None, exact=None, reference=None, title=None):
    """One panel per probe (scene probes first, then the solver diagnostics) against time.

    ``rows``: {column: array} (``Result.rows``), a probes.csv or a run folder; ``exact``:
    {probe: value} drawn as dashed lines (keys ending in ``_initial`` mark t = 0); ``reference``:
    {probe: (t, values)} drawn as a second curve (e.g. a VOF reference).  Saves a PNG to
    ``path`` when given (atomically) and returns the figure."""
    if path is not None:
        preload_matplotlib()
    import matplotlib.pyplot as plt

    if not isinstance(rows, dict):
        rows = read_probes(rows)
    t = np.asarray(rows["time"])
    probes = [k for k in rows if k != "time" and k not in _DIAGNOSTICS]
    cols = probes + [k for k in _DIAGNOSTICS if k in rows]
    n = len(cols)
    nc = 3
    nr = -(-n // nc)
    fig, axes = plt.subplots(nr, nc, figsize=(4.2 * nc, 2.6 * nr), squeeze=False)
    exact = exact or {}
    reference = reference or {}
    for ax, k in zip(axes.ravel(), cols):
        ax.plot(t, rows[k], lw=1.2, label="mpsjax")
        if k in reference:
            rt, rv = reference[k]
            ax.plot(rt, rv, "k-", lw=0.9, alpha=0.7, label="reference")
        if k in exact:
            ax.axhline(exact[k], color="k", ls="--", lw=0.8, label="exact")
        if k + "_initial" in exact:
            ax.plot([t[0] if len(t) else 0.0], [exact[k + "_initial"]], "k*", label="exact (t=0)")
        v = np.asarray(rows[k])
        if k in ("cg_residual", "dt") and len(v) and v.min() > 0 and v.max() > 10 * v.min():
            ax.set_yscale("log")
        ax.set_title(k, fontsize=9, y=1.0)   # a fixed place: not fitted to the tick labels
        ax.tick_params(labelsize=7)
        ax.locator_params(axis="x", nbins=4)
        if k in reference or k in exact or k + "_initial" in exact:
            ax.legend(fontsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    _fixed_margins(fig, bool(title))
    if path is not None:
        save_figure(fig, path, dpi=90)
    return fig


def _fixed_margins(fig, title):
    """Margins and gaps in inches, set by hand for the panels' small fonts (``tight_layout``
    measured every tick label: half the plot's time)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=0.6 / w, right=1 - 0.15 / w, bottom=0.45 / h,
                        top=1 - (0.6 if title else 0.3) / h, wspace=0.3, hspace=0.55)


def plot_particles(state, field="pressure", ax=None, axes=(0, 1), s=None, fluid_only=False,
                   cmap="viridis", slab=None):
    """Scatter the active particles of a State in the plane of ``axes``, coloured by ``field``
    (pressure, number_density, speed, flag, kind); ``slab=(axis, half_width)`` keeps only the
    particles with |x_axis| < half_width (a 3D mid-plane).  Returns the matplotlib Axes."""
    import matplotlib.pyplot as plt

    act = np.asarray(state.active)
    if fluid_only:
        act = act & (np.asarray(state.kind) == 0)
    if slab is not None:
        act = act & (np.abs(np.asarray(state.position)[:, slab[0]]) < slab[1])
    pos = np.asarray(state.position)[act]
    values = {
        "pressure": lambda: np.asarray(state.pressure)[act],
        "number_density": lambda: np.asarray(state.number_density)[act],
        "speed": lambda: np.linalg.norm(np.asarray(state.velocity)[act], axis=-1),
        "flag": lambda: np.asarray(state.flag)[act],
        "kind": lambda: np.asarray(state.kind)[act],
    }
    if field not in values:
        raise ValueError(f"plot_particles: field must be one of {sorted(values)}, got {field!r}")
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    sc = ax.scatter(pos[:, axes[0]], pos[:, axes[1]], c=values[field](), s=s or 4, cmap=cmap)
    ax.set_aspect("equal")
    ax.figure.colorbar(sc, ax=ax, label=field, shrink=0.8)
    return ax
