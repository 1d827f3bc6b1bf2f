"""One run on 1 and on N local devices (runtime.devices), alternated: loop time, compile time,
steps and the largest probe difference (docs/distributed.md).

    python scripts/bench_distributed.py [--devices 2] [--repeats 2] [--set key=value ...]

On CPU the devices are host devices (XLA_FLAGS=--xla_force_host_platform_device_count=N is set
here, before JAX starts); on a GPU machine they are the GPUs.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(ROOT / "configs" / "swirl2d.yaml"))
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args()
    os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={a.devices}")
    import jax
    import numpy as np
    import mpsjax

    built = {n: mpsjax.build(mpsjax.load_config(a.config, a.set + [f"runtime.devices={n}"]))
             for n in (1, a.devices)}
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, {built[1].state.n} particles")
    print("| devices | steps | loop s | compile s | max rel. probe difference to 1 device |")
    print("|---|---|---|---|---|")
    ref = None
    for _ in range(a.repeats):
        for n in (1, a.devices):
            t = time.perf_counter()
            res = mpsjax.simulate(built[n])
            _ = time.perf_counter() - t
            diff = ""
            if n == 1:
                ref = res.rows
            else:
                diff = max(float(np.max(np.abs(res.rows[k] - ref[k])) /
                                 max(float(np.max(np.abs(ref[k]))), 1e-300))
                           for k in ("p_centre", "p_abs_max", "u_max"))
                diff = f"{diff:.1e}"
            print(f"| {n} | {res.steps} | {res.wall_time_s:.2f} | {res.compile_time_s:.1f} | {diff} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
