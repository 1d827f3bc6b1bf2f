"""The calibration criteria of the smooth free surface (issue 13; docs/gradients.md), as a table:
  * a twin experiment (calibration.reference: run, truth alpha = 3, beta = 2) from (10, 10);
  * `mpsjax calibrate` against the shipped VOF reference from three starts.
``--landscape``: instead, J and dJ/dalpha of the twin along alpha = 1 ... 12 at beta = 10 and 2
(how flat the loss is where the fit starts).
Usage: python scripts/calibration_checks.py [--landscape] [--set key=value ...] [--out DIR]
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


def landscape(sets):
    cfg = mpsjax.load_config(ROOT / "configs" / "calibrate_swirl2d.yaml",
                             sets + ["calibration.reference=run"])
    print("| beta | alpha | J | dJ/dalpha | dJ/dbeta |")
    print("|---|---|---|---|---|")
    for b in (10.0, 2.0):
        for a in (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0):
            j, g = cal.loss_and_grad(cfg, {A: a, B: b})
            print(f"| {b:g} | {a:g} | {j:.4e} | {g[A]:+.3e} | {g[B]:+.3e} |", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", default=None)
    ap.add_argument("--landscape", action="store_true")
    args = ap.parse_args()
    if args.landscape:
        return landscape(args.set)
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
