"""swirl3d Case 4 to 0.5 s in float64 and float32, with and without the collision model that
configs/swirl3d.yaml ships (issue 13's float32 criterion; docs/method_notes.md, "Close pairs on
the swirl3d axis").  Prints one table row per run and the float32-float64 difference of the
probes of the shipped config.

    python scripts/swirl3d_float32.py [--t-end 0.5] [--set KEY=VALUE ...]

Each run takes ~3-4 min on a 2-core shared CPU.
"""
from __future__ import annotations

import argparse
import pathlib
import time

import numpy as np

import mpsjax
from mpsjax import metrics, references

ROOT = pathlib.Path(__file__).resolve().parents[1]
RUNS = {  # name: overrides of configs/swirl3d.yaml
    "float64, paper (effects=[])": ["precision=float64", "effects=[]"],
    "float64, collision (shipped)": ["precision=float64"],
    "float32, paper (effects=[])": ["precision=float32", "effects=[]"],
    "float32, collision (shipped)": ["precision=float32"],
}


def run(overrides):
    cfg = mpsjax.load_config(ROOT / "configs" / "swirl3d.yaml", overrides=overrides)
    tic = time.time()
    res = mpsjax.simulate(mpsjax.build(cfg))
    return res, time.time() - tic


def row(name, res, wall, ref):
    r = res.rows
    t, pc = np.asarray(r["time"]), np.asarray(r["p_centre"])
    tr, pr = ref.pressure_centre[:, 0], ref.pressure_centre[:, 1]
    err = "–"
    if t[-1] >= tr[-1] - 1e-9:   # relative L2 (metrics.pressure_history_error)
        err = "%.3f" % float(metrics.pressure_history_error(t, pc, tr, pr, (tr[0], tr[-1])))
    status = res.status if res.status == "completed" else f"{res.status} at {t[-1]:.3f} s ({res.reason})"
    return (f"| {name} | {status} | {len(t)} | {np.max(r['u_max']):.1f} | {np.max(r['p_abs_max']):.3g} "
            f"| {err} | {np.min(r['n_ratio_centre']):.3f} | {wall:.0f} |")


def difference(a, b):
    """Relative L2 difference of b's probes from a's, b interpolated to a's times."""
    t = np.asarray(a["time"])
    out = []
    for k in ("p_centre", "n_ratio_centre", "u_max"):
        va, vb = np.asarray(a[k]), np.interp(t, b["time"], b[k])
        out.append(f"{k} {np.sqrt(np.sum((vb - va) ** 2) / np.sum(va ** 2)):.3f}")
    return ", ".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=0.5)
    ap.add_argument("--set", action="append", default=[], help="extra KEY=VALUE for every run")
    a = ap.parse_args()
    ref = references.load("swirl3d_gerris_l6")
    print("| run | status | steps | max |u| [m/s] | max |p| [Pa] | p_centre L2 vs VOF (to 0.2 s) "
          "| min n/n0 centre | wall s |\n|---|---|---|---|---|---|---|---|")
    rows = {}
    for name, ov in RUNS.items():
        res, wall = run(ov + [f"time.t_end={a.t_end}"] + a.set)
        rows[name] = res.rows
        print(row(name, res, wall, ref), flush=True)
    print("float32 - float64 (collision), relative L2 over the run:",
          difference(rows["float64, collision (shipped)"], rows["float32, collision (shipped)"]))


if __name__ == "__main__":
    main()
