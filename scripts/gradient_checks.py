"""Issue 13's differentiability criteria on configs/calibrate_swirl2d.yaml, as tables
(docs/gradients.md):
  fd    dJ/dalpha, dJ/dbeta from ``loss_and_grad`` against central differences at relative steps
        h = 2e-3 ... 1e-4, the ratio of successive errors (4 where the error is the h^2 term of
        the loss's curvature) and the Richardson extrapolation (4 D(h/2) - D(h)) / 3;
  scan  21 values of alpha over +-1e-3 (relative): the largest deviation / J from polynomial
        fits of degree 2, 3 and 4 (a smooth loss leaves the degree-2 fit by its cubic term, a
        jump leaves every fit), and the switches that changed between neighbouring values
        (CG iteration counts, neighbour-list rebuilds); each scan is kept in /tmp/scan_A_B.npz.
Usage: python scripts/gradient_checks.py fd|scan [--point A,B ...] [--set key=value ...]
"""
import argparse
import time
from pathlib import Path

import numpy as np

import mpsjax
from mpsjax import calibration as cal

ROOT = Path(__file__).resolve().parents[1]
A, B = "anticlustering.alpha", "anticlustering.beta"
POINTS = [(1.0, 2.0), (3.0, 2.0), (0.3, 0.5), (6.0, 6.0)]
STEPS = (2e-3, 1e-3, 5e-4, 2.5e-4, 1e-4)


def central(cfg, values, key, h):
    """(J(x(1 + h)) - J(x(1 - h))) / (2 h x): the central difference at relative step h."""
    x = values[key]
    up = cal.loss(cfg, {**values, key: x * (1 + h)})
    down = cal.loss(cfg, {**values, key: x * (1 - h)})
    return (up - down) / (2 * h * x)


def fd_table(cfg, points):
    print("| (alpha, beta) | key | autodiff | " + " | ".join(f"h = {h:g}" for h in STEPS)
          + " | error ratios | Richardson (1e-3, 5e-4) | Richardson (2e-4, 1e-4) |")
    print("|---" * (6 + len(STEPS)) + "|")
    for a, b in points:
        vals = {A: a, B: b}
        _, g = cal.loss_and_grad(cfg, vals)
        for key in (A, B):
            d = {h: central(cfg, vals, key, h) for h in STEPS + (2e-4,)}
            err = [d[h] / g[key] - 1 for h in STEPS]
            ratios = [(d[h1] - g[key]) / (d[h2] - g[key]) for h1, h2 in zip(STEPS, STEPS[1:])]
            rich = (4 * d[5e-4] - d[1e-3]) / 3
            rich2 = (4 * d[1e-4] - d[2e-4]) / 3
            print(f"| ({a:g}, {b:g}) | {key.split('.')[1]} | {g[key]:.6e} | "
                  + " | ".join(f"{100 * e:+.4f} %" for e in err)
                  + " | " + ", ".join(f"{r:.2f}" for r in ratios)
                  + f" | {100 * (rich / g[key] - 1):+.4f} % | {100 * (rich2 / g[key] - 1):+.4f} % |",
                  flush=True)


def scan(cfg, a, b, n=21, half=1e-3):
    """(xs, J, per-step CG iterations, rebuilds) over alpha (1 + linspace(-half, half, n))."""
    p = cal.problem(cfg)
    xs = a * (1 + np.linspace(-half, half, n))
    js, its, rebuilds = [], [], []
    for x in xs:
        j, (fin, rows) = p._run("loss", {A: x, B: b})
        js.append(float(j))
        its.append(np.asarray(rows["cg_iterations"]))
        rebuilds.append(int(fin.nbrs.rebuilds))
    return xs, np.array(js), np.array(its), np.array(rebuilds)


def deviations(xs, js, x0):
    """max |J - fit| / mean J for polynomial fits of degree 2, 3, 4 in (x - x0)/x0."""
    t = (xs - x0) / x0
    return [float(np.max(np.abs(js - np.polyval(np.polyfit(t, js, k), t))) / np.mean(js))
            for k in (2, 3, 4)]


def scan_table(cfg, points):
    print("| (alpha, beta) | dev. deg 2 | dev. deg 3 | dev. deg 4 | largest 2nd difference / J "
          "(between) | CG counts changed (pairs of neighbours) | rebuilds | wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for a, b in points:
        t0 = time.time()
        xs, js, its, reb = scan(cfg, a, b)
        dev = deviations(xs, js, a)
        d2 = np.abs(np.diff(js, 2)) / np.mean(js)
        k = int(np.argmax(d2))
        changed = sum(int(np.any(its[i] != its[i + 1])) for i in range(len(xs) - 1))
        print(f"| ({a:g}, {b:g}) | {dev[0]:.2e} | {dev[1]:.2e} | {dev[2]:.2e} | {d2[k]:.2e} "
              f"({k}-{k + 2}) | {changed} of {len(xs) - 1} | {sorted(set(reb.tolist()))} | "
              f"{time.time() - t0:.0f} |", flush=True)
        np.savez(f"/tmp/scan_{a:g}_{b:g}.npz", xs=xs, js=js, its=its, reb=reb)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=("fd", "scan"))
    ap.add_argument("--point", action="append", default=[], help="alpha,beta (default: the four)")
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    points = [tuple(float(v) for v in s.split(",")) for s in args.point] or POINTS
    cfg = mpsjax.load_config(ROOT / "configs" / "calibrate_swirl2d.yaml", args.set)
    (fd_table if args.what == "fd" else scan_table)(cfg, points)


if __name__ == "__main__":
    main()
