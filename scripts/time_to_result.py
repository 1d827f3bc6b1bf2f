"""Time to first result of the elliptical drop (issue 15): import, build, compile, loop, outputs
and the whole process, with a cold and a warm persistent compilation cache, beside PySPH's IISPH
``elliptical_drop`` when PySPH is installed (else the figure issue 15 quotes).

Every measurement is a fresh subprocess.  "phases" runs the API step by step
(``import mpsjax``, ``mpsjax.build``, ``mpsjax.simulate``, ``mpsjax.write_outputs``); "whole
process" is the command a user types, ``python -m mpsjax.cli run CONFIG --out DIR --quiet``
(VTK snapshots and probes.png included), timed from outside.  Cold: an empty cache directory
(MPSJAX_CACHE_DIR); warm: the same directory after one run.  Repeats alternate cold and warm.

    python scripts/time_to_result.py [--config configs/elliptical_drop2d.yaml] [--repeat 2]
        [--set KEY=VALUE ...] [--no-pysph] [--pysph-cmd "pysph run elliptical_drop ..."]
        [--baseline /work/main]   # the same command from another checkout, cold and warm,
                                  # right after ours in every repeat
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYSPH_QUOTED = "23.6-25.1 s quiet, 23.5-27.7 s loaded (issue 15, PySPH 1.0b2 IISPH, 5025 particles)"
PYSPH_CMD = "pysph run elliptical_drop --scheme iisph --disable-output"

PHASES = r"""
import json, sys, time, tempfile
t0 = time.perf_counter()
from jax import monitoring
ev = {"requests": 0, "hits": 0}
def listen(e, **kw):
    if e == "/jax/compilation_cache/compile_requests_use_cache": ev["requests"] += 1
    if e == "/jax/compilation_cache/cache_hits": ev["hits"] += 1
monitoring.register_event_listener(listen)
chunk = {"traces": 0, "trace": 0.0, "lower": 0.0, "compile": 0.0}
STAGE = {"/jax/core/compile/jaxpr_trace_duration": "trace",
         "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
         "/jax/core/compile/backend_compile_duration": "compile"}
def duration(e, secs, fun_name="", **kw):   # the jitted chunk's stages (jax.monitoring)
    if e in STAGE and fun_name in ("chunk", "jit(chunk)"):
        chunk[STAGE[e]] += secs
        chunk["traces"] += e.endswith("jaxpr_trace_duration")
monitoring.register_event_duration_secs_listener(duration)
t = {}
import mpsjax
t["import"] = time.perf_counter() - t0
s = time.perf_counter()
cfg = mpsjax.load_config(sys.argv[1], json.loads(sys.argv[2]))
b = mpsjax.build(cfg)
t["build"] = time.perf_counter() - s
s = time.perf_counter()
res = mpsjax.simulate(b)
sim = time.perf_counter() - s
t["compile"], t["loop"] = res.compile_time_s, res.wall_time_s
t["allocate + trace"] = sim - res.compile_time_s - res.wall_time_s
s = time.perf_counter()
with tempfile.TemporaryDirectory() as d:
    mpsjax.write_outputs(d, b, res)
t["outputs"] = time.perf_counter() - s
t["in process"] = time.perf_counter() - t0
a = float(res.rows["semi_major"][-1]); a_exact = b.scene.exact["semi_major_end"]
print(json.dumps(dict(times=t, steps=res.steps, n=int(b.state.position.shape[0]),
                      status=res.status, semi_major_error=a / a_exact - 1,
                      compilations=ev["requests"], new_compilations=ev["requests"] - ev["hits"],
                      chunk=chunk)))
"""


def _env(cache, root=ROOT):
    env = dict(os.environ, MPSJAX_CACHE_DIR=str(cache), PYTHONPATH=str(root))
    env.pop("MPSJAX_TEST_CACHE_DIR", None)
    return env


def phases(config, sets, cache):
    """{phase: seconds} and the run's facts, from a fresh process."""
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", PHASES, config, json.dumps(sets)], cwd=ROOT,
                         env=_env(cache), capture_output=True, text=True)
    wall = time.perf_counter() - t
    if out.returncode:
        raise SystemExit(f"phases run failed:\n{out.stderr[-3000:]}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["times"]["process (phases)"] = wall
    return r


def whole(config, sets, cache, root=ROOT):
    """Seconds of ``mpsjax run CONFIG --out DIR --quiet`` in a fresh process (``root``: the
    checkout whose mpsjax runs: run from its root, since ``python -m`` puts the working
    directory first on sys.path)."""
    with tempfile.TemporaryDirectory() as out_dir:
        cmd = [sys.executable, "-m", "mpsjax.cli", "run", str((ROOT / config).resolve()),
               "--out", out_dir, "--quiet"]
        for s in sets:
            cmd += ["--set", s]
        t = time.perf_counter()
        out = subprocess.run(cmd, cwd=root, env=_env(cache, root), capture_output=True, text=True)
        wall = time.perf_counter() - t
    if out.returncode:
        raise SystemExit(f"mpsjax run failed:\n{out.stderr[-3000:]}")
    return wall


def pysph(cmd):
    """Seconds of the PySPH command in a fresh process (None when it is not installed)."""
    argv = shlex.split(cmd)
    if shutil.which(argv[0]) is None:
        return None
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        out = subprocess.run(argv + ["-d", d], capture_output=True, text=True)
        wall = time.perf_counter() - t
    if out.returncode:
        print(f"PySPH failed ({cmd}): {out.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return None
    return wall


def _fmt(values):
    if not values:
        return "-"
    m = statistics.median(values)
    return f"{m:6.2f}" + (f" ({min(values):.2f}-{max(values):.2f})" if len(values) > 1 else "")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/elliptical_drop2d.yaml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-pysph", action="store_true")
    ap.add_argument("--pysph-cmd", default=PYSPH_CMD)
    ap.add_argument("--baseline", metavar="CHECKOUT", help="also time the whole process of "
                    "another checkout's mpsjax (e.g. the main branch), alternated with ours")
    args = ap.parse_args()
    rows = {"cold": [], "warm": []}
    runs = {"cold": [], "warm": [], "pysph": [], "baseline cold": [], "baseline warm": []}
    facts = {}
    load = [os.getloadavg()[0]]
    for _ in range(args.repeat):
        for kind in ("phases", "whole"):
            cache = Path(tempfile.mkdtemp(prefix="mpsjax-xla-"))
            try:
                for temp in ("cold", "warm"):
                    if kind == "phases":
                        r = phases(args.config, args.set, cache)
                        rows[temp].append(r["times"])
                        facts[temp] = r
                    else:
                        runs[temp].append(whole(args.config, args.set, cache))
                    load.append(os.getloadavg()[0])
            finally:
                shutil.rmtree(cache, ignore_errors=True)
        if args.baseline:       # its cold and warm whole process, right after ours
            with tempfile.TemporaryDirectory() as cache:
                for temp in ("cold", "warm"):
                    runs["baseline " + temp].append(whole(args.config, args.set, cache,
                                                          Path(args.baseline)))
                    load.append(os.getloadavg()[0])
        if not args.no_pysph:
            w = pysph(args.pysph_cmd)
            if w is not None:
                runs["pysph"].append(w)
    f = facts["warm"]
    print(f"{args.config} {' '.join(args.set)}: {f['n']} particles, {f['steps']} steps, "
          f"{f['status']}, semi-major axis error {100 * f['semi_major_error']:+.2f} %")
    print(f"XLA compile requests per process: cold {facts['cold']['compilations']} "
          f"({facts['cold']['new_compilations']} compiled), warm {f['compilations']} "
          f"({f['new_compilations']} compiled)")
    for temp in ("cold", "warm"):
        c = facts[temp]["chunk"]
        print(f"the jitted chunk, {temp}: traced {c['traces']} time(s); trace {c['trace']:.2f} s, "
              f"lower to MLIR {c['lower']:.2f} s, XLA compile or cache read {c['compile']:.2f} s")
    print(f"load average (1 min) during the runs: {min(load):.2f}-{max(load):.2f}; "
          f"{args.repeat} repeat(s): median (min-max) [s]")
    print(f"{'':26s} {'cold cache':>22s} {'warm cache':>22s}")
    for phase in rows["cold"][0]:
        print(f"{phase:26s} {_fmt([r[phase] for r in rows['cold']]):>22s} "
              f"{_fmt([r[phase] for r in rows['warm']]):>22s}")
    print(f"{'whole process (mpsjax run)':26s} {_fmt(runs['cold']):>22s} {_fmt(runs['warm']):>22s}")
    if runs["baseline cold"]:
        print(f"{'whole process, ' + args.baseline:26s} {_fmt(runs['baseline cold']):>22s} "
              f"{_fmt(runs['baseline warm']):>22s}")
    if runs["pysph"]:
        p = statistics.median(runs["pysph"])
        print(f"PySPH whole process ({args.pysph_cmd}): {_fmt(runs['pysph'])} s; mpsjax / PySPH: "
              f"cold {statistics.median(runs['cold']) / p:.2f}, "
              f"warm {statistics.median(runs['warm']) / p:.2f}")
    else:
        print(f"PySPH not installed here; its whole process: {PYSPH_QUOTED}")


if __name__ == "__main__":
    main()
