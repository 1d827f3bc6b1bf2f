"""Peak RSS of short ``mpsjax run``s against ``mpsjax.resources`` (docs/config.md, "Input
validation and resource limits").

Each case runs ``python -m mpsjax.cli run`` in a fresh interpreter; its peak RSS comes from
``os.wait4`` (ru_maxrss of that child alone).  Prints a table (and --json FILE writes the rows)
with the estimate's counts, the estimated and the measured bytes and their ratio.

    python scripts/resource_calibration.py [--only swirl3d] [--json rows.json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# (config, overrides): short runs at modest sizes
CASES = [
    ("swirl2d", ["particles.spacing=0.1", "time.t_end=0.01"]),
    ("swirl3d", ["particles.spacing=0.05", "time.t_end=0.02"]),
    ("swirl3d", ["particles.spacing=0.04", "time.t_end=0.02"]),
    ("swirl3d", ["particles.spacing=0.0333", "time.t_end=0.01"]),
    ("dambreak3d", ["particles.spacing=0.02", "time.t_end=0.01"]),
    ("dambreak3d", ["particles.spacing=0.014", "time.t_end=0.005"]),
    ("jet3d", ["time.t_end=2e-6"]),
    ("jet3d", ["time.t_end=2e-6", "gas.cells_per_mm=24"]),
    ("jet3d", ["time.t_end=1e-5"]),
]


def measure(config, overrides):
    """(peak RSS in bytes, wall seconds, return code) of one run in a fresh interpreter."""
    with tempfile.TemporaryDirectory() as tmp:
        args = [sys.executable, "-m", "mpsjax.cli", "run", str(ROOT / "configs" / f"{config}.yaml"),
                "--out", str(Path(tmp) / "run"), "--quiet"]
        for ov in overrides:
            args += ["--set", ov]
        t0 = time.monotonic()
        p = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _, status, ru = os.wait4(p.pid, 0)
        err = p.stderr.read().decode(errors="replace")
        rc = os.waitstatus_to_exitcode(status)
        summary = Path(tmp) / "run" / "summary.json"
        s = json.loads(summary.read_text()) if summary.exists() else {}
        if rc != 0:
            print(f"  {config} {overrides}: exit {rc}: {err.strip().splitlines()[-1:]}",
                  file=sys.stderr)
        return ru.ru_maxrss * 1024, time.monotonic() - t0, rc, s


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only")
    ap.add_argument("--json", help="write the measured rows here")
    ap.add_argument("--rows", help="tabulate measured rows from this file (no runs) against the "
                                   "current coefficients")
    a = ap.parse_args()
    from mpsjax.config import estimate, load_config
    if a.rows:
        rows = json.loads(Path(a.rows).read_text())
    else:
        rows = []
        for config, ov in CASES:
            if a.only and config != a.only:
                continue
            rss, wall, rc, s = measure(config, ov)
            rows.append(dict(config=config, overrides=ov, rc=rc, peak_rss=rss, wall_s=wall,
                             steps=s.get("steps"), n=s.get("n_particles")))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        if a.json:
            Path(a.json).write_text(json.dumps(rows, indent=1))
    print(f"| config | overrides | particles | slots | gas cells | estimate MB | peak RSS MB "
          f"| estimate / RSS |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        est = estimate(load_config(ROOT / "configs" / f"{r['config']}.yaml", r["overrides"]))
        print(f"| {r['config']} | {' '.join(r['overrides'])} | {est.particles} | {est.slots} | "
              f"{est.gas_cells} | {est.bytes / 1e6:.0f} | {r['peak_rss'] / 1e6:.0f} | "
              f"{est.bytes / r['peak_rss']:.2f} |")


if __name__ == "__main__":
    main()
