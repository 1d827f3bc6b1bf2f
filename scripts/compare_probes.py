"""Compare the probes.csv / sweep.csv of two sets of runs (scripts/probe_runs.sh) column by column.

    python scripts/compare_probes.py BASELINE_DIR NEW_DIR

For every CSV under BASELINE_DIR (relative path kept), prints the max relative difference per
numeric column, max |a - b| / max(|a|, |b|, tiny), and the non-numeric columns that differ; exit
status 1 if any numeric column differs by more than --tol (default 1e-12) or the row counts or
column sets differ."""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


def read(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return (list(rows[0]) if rows else []), rows


def as_float(values):
    try:
        return np.array([float(v) for v in values])
    except ValueError:
        return None


def compare(a_path, b_path, tol):
    cols_a, ra = read(a_path)
    cols_b, rb = read(b_path)
    ok = True
    if cols_a != cols_b:
        print(f"  columns differ: {cols_a} vs {cols_b}")
        ok = False
    if len(ra) != len(rb):
        print(f"  rows differ: {len(ra)} vs {len(rb)}")
        ok = False
    n = min(len(ra), len(rb))
    for c in [c for c in cols_a if c in cols_b]:
        va, vb = [r[c] for r in ra[:n]], [r[c] for r in rb[:n]]
        fa, fb = as_float(va), as_float(vb)
        if fa is None or fb is None:
            same = va == vb
            print(f"  {c:28s} {'equal' if same else 'DIFFERENT (text)'}")
            ok &= same
            continue
        both_nan = np.isnan(fa) & np.isnan(fb)
        scale = np.maximum(np.maximum(np.abs(fa), np.abs(fb)), np.finfo(float).tiny)
        rel = np.where(both_nan, 0.0, np.abs(fa - fb) / scale)
        worst = float(np.nanmax(rel)) if n else 0.0
        worst = np.inf if np.isnan(rel).any() else worst
        print(f"  {c:28s} max rel diff {worst:.3e}")
        ok &= worst <= tol
    return ok


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("baseline")
    p.add_argument("new")
    p.add_argument("--tol", type=float, default=1e-12)
    a = p.parse_args(argv)
    base, new = Path(a.baseline), Path(a.new)
    ok = True
    for f in sorted(base.rglob("*.csv")):
        rel = f.relative_to(base)
        print(rel)
        if not (new / rel).exists():
            print("  missing in the new runs")
            ok = False
            continue
        ok &= compare(f, new / rel, a.tol)
    print("equal to tolerance" if ok else "DIFFERENCES above tolerance")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
