"""The calibration criteria of the smooth free surface (issue 13; docs/gradients.md), as a table:
  * a twin experiment (calibration.reference: run, truth alpha = 3, beta = 2) from (10, 10);
  * `mpsjax calibrate` against the shipped VOF reference from three starts.
Usage: python scripts/calibration_checks.py [--set key=value ...] [--out DIR]
"""
import argparse
import tempfile
import time
from pathlib import Path

import mpsjax
from mpsjax import calibration as cal

ROOT = Path(__file__).resolve().parents[1]
A, B = "anticlustering.alpha", "anticlustering.beta"


def start(alpha, beta):
    return ("calibration.parameters={%s: {initial: %r, lower: 0, upper: 12}, "
            "%s: {initial: %r, lower: 0, upper: 12}}" % (A, alpha, B, beta))


def fit(sets, out):
    cfg = mpsjax.load_config(ROOT / "configs" / "calibrate_swirl2d.yaml", sets)
    t0 = time.time()
    res = cal.calibrate(cfg, out, fresh=True)
    return res, time.time() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp())
    runs = [("twin (10, 10)", ["calibration.reference=run", start(10.0, 10.0)]),
            ("vof (10, 10)", [start(10.0, 10.0)]),
            ("vof (1, 1)", [start(1.0, 1.0)]),
            ("vof (6, 0.5)", [start(6.0, 0.5)])]
    print("| run | loss start | loss end | ratio | alpha | beta | wall [s] |")
    print("|---|---|---|---|---|---|---|")
    for i, (name, sets) in enumerate(runs):
        res, wall = fit(args.set + sets, out / f"run{i}")
        l0, l1 = res["loss_initial"], res["loss_final"]
        pf = res["params_final"]
        print(f"| {name} | {l0:.4e} | {l1:.4e} | {l0 / l1:.1f} | {pf[A]:.4f} | {pf[B]:.4f} | "
              f"{wall:.0f} |", flush=True)


if __name__ == "__main__":
    main()
