#!/usr/bin/env python
"""Speed benchmark: per scene and scheme, particles, steps, wall time per step after compile,
particle-steps/s, CG iterations per step, compile time and peak memory.  Each case runs in its
own process (clean peak RSS).  Prints a markdown table; targets in docs/benchmarks.md.

    .venv/bin/python scripts/bench.py [--quick] [--paper] [--repeat N] [--scenes a,b]
    .venv/bin/python scripts/bench.py --scaling [--sizes 0.05,0.025,0.0125] [--set key=value ...]
                                      [--preconditioner jacobi,two_level,auto]

--scaling runs swirl3d Case 4 in float64 at l0 = 0.05, 0.025, 0.0125 (9,261 / 68,921 / 531,441
particles, a few steps each, see SCALING) and prints, per preconditioner (``--preconditioner``,
comma-separated, default the config's) and size, us per particle-step, CG iterations per step,
peak RSS, and the memory slope per particle between consecutive sizes (issue 15), then the ratios
largest / smallest size.

--paper runs every case a second time, alternated, with the paper's free surface and switches
(mpsjax.surface.PAPER_SETTINGS, no 'shifting' or 'collision') and adds the ms/step ratio of the two.
--repeat N makes N alternated rounds and reports each case's fastest (one short run per case is
noisy by up to 1.5x on this machine).  --scenes runs only the named cases (comma-separated).
"""
import argparse
import json
import os
import platform
import subprocess
import sys

CASES = [
    # (scene, overrides)
    ("swirl2d", ["scheme=MPS-HS-HL-ECS-GC-OK-AC", "time.t_end=0.1"]),
    ("swirl3d", ["scheme=MPS-HS-HL-ECS-GC-BK-AC", "time.t_end=0.1"]),
    ("elliptical_drop2d", []),
    ("hydrostatic2d", ["time.t_end=0.2"]),
    ("dambreak2d", ["time.t_end=0.2"]),
]

# (spacing, t_end): a few steps each (dt = 0.2 l0 / 5 m/s)
SCALING = [(0.05, 0.02), (0.025, 0.01), (0.0125, 0.001)]

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, ".")
import mpsjax
from mpsjax.api import summary
paper = sys.argv[2] == "paper"
from mpsjax.effects import paper_effects
from mpsjax.surface import PAPER_SETTINGS
ov = sys.argv[3:] + (list(PAPER_SETTINGS) if paper else [])
cfg = mpsjax.load_config(f"configs/{sys.argv[1]}.yaml", overrides=ov)
if paper:
    cfg["effects"] = paper_effects(cfg["effects"])
b = mpsjax.build(cfg)
r = mpsjax.simulate(b)
s = summary(b, r)
s["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
if "semi_major" in r.rows:
    s["semi_major_err"] = abs(r.rows["semi_major"][-1] / b.scene.exact["semi_major_end"] - 1)
print("RESULT " + json.dumps(s))
"""


def _child(root, scene, variant, ov):
    """One case in its own process: its summary (with peak RSS), or None if it failed."""
    p = subprocess.run([sys.executable, "-c", CHILD, scene, variant, *ov], cwd=root,
                       capture_output=True, text=True)
    line = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
    if not line:
        print(f"{scene} ({variant}, {' '.join(ov)}): failed (rc {p.returncode})\n"
              f"{p.stderr[-2000:]}", file=sys.stderr)
        return None
    return json.loads(line[0][7:])


def scaling(root, spacings, extra, preconditioners=(None,)):
    """swirl3d Case 4, float64, at each spacing: the table of issue 15 (memory and linear cost)."""
    t_end = dict(SCALING)
    print("| preconditioner | l0 | particles | steps | status | us/particle-step | CG it/step "
          "| peak RSS MB | RSS slope kB/particle | compile s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for pc in preconditioners:
        prev, first = None, None
        for l0 in spacings:
            ov = ["scheme=MPS-HS-HL-ECS-GC-BK-AC", "precision=float64", f"particles.spacing={l0}",
                  f"time.t_end={t_end.get(l0, 0.02 * l0 / 0.05)}", *extra]
            ov += [] if pc is None else [f"pressure.preconditioner={pc}"]
            s = _child(root, "swirl3d", "default", ov)
            if s is None:
                print(f"| {pc} | {l0} | - | - | failed | - | - | - | - | - |", flush=True)
                continue
            n, steps = s["n_particles"], max(s["steps"], 1)
            us = 1e6 * s["wall_time_s"] / (steps * n)
            slope = "-" if prev is None else \
                f"{1e3 * (s['peak_rss_mb'] - prev[1]) * 1.048576 / (n - prev[0]):.2f}"
            used = s["preconditioner"] + (f" ({s['coarse_size']} cells)"
                                          if s["preconditioner"] == "two_level" else "")
            print(f"| {pc or 'config'}: {used} | {l0} | {n} | {s['steps']} | {s['status']} "
                  f"| {us:.1f} | {s['cg_iterations_mean']:.1f} | {s['peak_rss_mb']:.0f} | {slope} "
                  f"| {s['compile_time_s']:.1f} |", flush=True)
            prev = (n, s["peak_rss_mb"])
            first = first or (us, s["cg_iterations_mean"])
            last = (us, s["cg_iterations_mean"])
        if first and len(spacings) > 1:
            print(f"| {pc or 'config'}: largest / smallest | | | | | {last[0] / first[0]:.2f} "
                  f"| {last[1] / first[1]:.2f} | | | |", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--paper", action="store_true", help="also the paper's free surface, alternated")
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds over the cases (alternated); each row is its fastest round")
    ap.add_argument("--scenes", default=None, help="only these cases (comma-separated scene names)")
    ap.add_argument("--scaling", action="store_true", help="swirl3d at three sizes (issue 15)")
    ap.add_argument("--sizes", default=",".join(str(l0) for l0, _ in SCALING),
                    help="--scaling: comma-separated spacings l0")
    ap.add_argument("--set", action="append", default=[], help="--scaling: extra key=value")
    ap.add_argument("--preconditioner", default=None,
                    help="--scaling: comma-separated pressure.preconditioner values, one table each")
    args = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if args.scaling:
        pcs = args.preconditioner.split(",") if args.preconditioner else [None]
        scaling(root, [float(v) for v in args.sizes.split(",")], args.set, pcs)
        return
    cases = CASES
    if args.scenes:
        names = args.scenes.split(",")
        unknown = sorted(set(names) - {scene for scene, _ in CASES})
        if unknown:
            ap.error(f"--scenes: no case {', '.join(unknown)} ({', '.join(s for s, _ in CASES)})")
        cases = [c for c in CASES if c[0] in names]
    best = {}   # (scene, variant) -> the summary of its fastest repeat
    for _ in range(args.repeat):
        for scene, ov in cases:
            if args.quick:
                ov = [o if not o.startswith("time.t_end") else "time.t_end=0.02" for o in ov]
            for variant in (["default", "paper"] if args.paper else ["default"]):
                s = _child(root, scene, variant, ov)
                if s is None:
                    continue
                s["variant"] = variant
                old = best.get((scene, variant))
                if old is None or s["wall_time_s"] < old["wall_time_s"]:
                    best[(scene, variant)] = s
    rows = list(best.values())
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}, "
          f"jax {rows[0]['jax_version'] if rows else '?'}, device {rows[0]['device'] if rows else '?'}")
    print()
    print("| scene | scheme | free surface | precision | particles | steps | status | ms/step "
          "| particle-steps/s | CG it/step | compile s | peak RSS MB | note |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    ms_of = {}
    for s in rows:
        ms = 1e3 * s["wall_time_s"] / max(s["steps"], 1)
        ms_of[(s["scene"], s["variant"])] = ms
        note = ""
        if "semi_major_err" in s:
            note = f"semi-major error {100 * s['semi_major_err']:.2f}%, wall {s['wall_time_s']:.1f} s"
        if s["variant"] == "paper" and (s["scene"], "default") in ms_of:
            note += f" default/paper ms per step {ms_of[(s['scene'], 'default')] / ms:.2f}"
        print(f"| {s['scene']} | {s['scheme']} | {s['variant']} | {s['precision']} "
              f"| {s['n_particles']} | {s['steps']} "
              f"| {s['status']} | {ms:.1f} | {s['particle_steps_per_s']:.0f} "
              f"| {s['cg_iterations_mean']:.1f} | {s['compile_time_s']:.1f} | {s['peak_rss_mb']:.0f} "
              f"| {note} |")


if __name__ == "__main__":
    main()
