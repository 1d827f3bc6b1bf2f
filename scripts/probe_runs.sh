#!/usr/bin/env bash
# The runs whose probes.csv / sweep.csv issue 14 compares before and after the driver refactor:
#   scripts/probe_runs.sh OUTDIR   (then: python scripts/compare_probes.py BASELINE OUTDIR)
set -eu
out=${1:?usage: probe_runs.sh OUTDIR}
cd "$(dirname "$0")/.."
mp=.venv/bin/mpsjax
fast="--set output.vtk=false --set output.plots=false --set checkpoint.every_minutes=0 --quiet"
$mp run configs/swirl2d.yaml --out "$out/swirl2d" $fast
$mp run configs/elliptical_drop2d.yaml --out "$out/elliptical_drop2d" $fast
$mp run configs/dambreak2d.yaml --out "$out/dambreak2d" --set time.t_end=0.2 $fast
$mp run configs/jet2d.yaml --out "$out/jet2d" $fast
$mp sweep configs/sweep_swirl2d.yaml --out "$out/sweep" --quiet
