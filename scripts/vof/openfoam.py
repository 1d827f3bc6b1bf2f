#!/usr/bin/env python
"""OpenFOAM interFoam (algebraic VOF with MULES) reference for the 2D swirling square.

Writes a case (single-block graded mesh: uniform cells of size h in |x|, |y| < 1.25 m, growing
by 8 % per cell out to |x|, |y| = 5 m; one cell in z, front/back empty), initial fields 0/U and
0/alpha.water written directly from Python (no setFields), runs blockMesh, postProcess
writeCellCentres and interFoam, and extracts the same reference layout as scripts/vof/gerris.py.

    python scripts/vof/openfoam.py --cell 0.03125 --out mpsjax/data/swirl2d_openfoam_h31
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from extract import iso_points, lattice_field, write_reference  # noqa: E402

WATER = {"density": 1000.0, "viscosity": 1.0e-3}
AIR = {"density": 1.2, "viscosity": 1.8e-5}
FINE, OUTER, GROWTH = 1.25, 5.0, 1.08     # fine half-width, domain half-width [m], cell growth
OMEGA, LENGTH = 10.0, 1.0

HEADER = """FoamFile
{{
    version 2.0; format ascii; class {cls}; object {obj};
}}
"""


def _foam(path, cls, obj, body):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(HEADER.format(cls=cls, obj=obj) + body)


def grading(h):
    """blockMesh multi-grading of one axis: outer section (geometric, growth GROWTH, innermost
    cell ~ h), uniform centre section of 2 FINE / h cells, mirrored outer section."""
    nc = int(round(2 * FINE / h))
    if abs(nc * h - 2 * FINE) > 1e-9 or abs((FINE - LENGTH / 2) / h - round((FINE - LENGTH / 2) / h)) > 1e-9:
        raise ValueError(f"--cell {h}: 2*{FINE} and {FINE - LENGTH / 2} must be multiples of the cell")
    L = OUTER - FINE
    n = max(1, int(round(math.log(1 + L * (GROWTH - 1) / (h * GROWTH)) / math.log(GROWTH))))
    r = GROWTH ** (n - 1)
    return n, nc, f"(({L} {n} {1 / r:.8g}) ({2 * FINE} {nc} 1) ({L} {n} {r:.8g}))"


def write_numerics(case):
    """system/fvSchemes and fvSolution of an interFoam case: the damBreak tutorial's schemes
    (vanLeer + MULES, PIMPLE with 3 correctors) with tighter tolerances (1e-8)."""
    _foam(f"{case}/system/fvSchemes", "dictionary", "fvSchemes", """
ddtSchemes { default Euler; }
gradSchemes { default Gauss linear; }
divSchemes { div(rhoPhi,U) Gauss linearUpwind grad(U); div(phi,alpha) Gauss vanLeer;
             div(phirb,alpha) Gauss linear; div(((rho*nuEff)*dev2(T(grad(U))))) Gauss linear; }
laplacianSchemes { default Gauss linear corrected; }
interpolationSchemes { default linear; }
snGradSchemes { default corrected; }
""")
    _foam(f"{case}/system/fvSolution", "dictionary", "fvSolution", """
solvers
{
    "alpha.water.*" { nAlphaCorr 2; nAlphaSubCycles 1; cAlpha 1; MULESCorr yes; nLimiterIter 5;
                      solver smoothSolver; smoother symGaussSeidel; tolerance 1e-8; relTol 0; }
    "pcorr.*" { solver PCG; preconditioner DIC; tolerance 1e-8; relTol 0; }
    p_rgh { solver PCG; preconditioner DIC; tolerance 1e-8; relTol 0.01; }
    p_rghFinal { $p_rgh; relTol 0; }
    U { solver smoothSolver; smoother symGaussSeidel; tolerance 1e-8; relTol 0; }
}
PIMPLE { momentumPredictor no; nOuterCorrectors 1; nCorrectors 3; nNonOrthogonalCorrectors 0; }
relaxationFactors { equations { ".*" 1; } }
""")


def write_case(case, h, t_end, contour_every):
    n, nc, g = grading(h)
    N = 2 * n + nc
    dz = h
    v = [(-OUTER, -OUTER), (OUTER, -OUTER), (OUTER, OUTER), (-OUTER, OUTER)]
    verts = " ".join(f"({x} {y} {z})" for z in (-dz / 2, dz / 2) for x, y in v)
    _foam(f"{case}/system/blockMeshDict", "dictionary", "blockMeshDict", f"""
convertToMeters 1;
vertices ({verts});
blocks ( hex (0 1 2 3 4 5 6 7) ({N} {N} 1) simpleGrading ({g} {g} 1) );
boundary
(
    outer {{ type patch; faces ((0 4 7 3) (1 2 6 5) (0 1 5 4) (3 7 6 2)); }}
    frontAndBack {{ type empty; faces ((0 3 2 1) (4 5 6 7)); }}
);
""")
    _foam(f"{case}/system/controlDict", "dictionary", "controlDict", f"""
application interFoam; startFrom startTime; startTime 0; stopAt endTime; endTime {t_end};
deltaT 1e-4; writeControl adjustable; writeInterval {contour_every}; purgeWrite 0;
writeFormat ascii; writePrecision 8; writeCompression off; timeFormat general; timePrecision 8;
runTimeModifiable no; adjustTimeStep yes; maxCo 0.5; maxAlphaCo 0.5; maxDeltaT 1e-3;
functions
{{
    centre {{ type probes; libs ("libsampling.so"); writeControl timeStep; writeInterval 1;
              interpolationScheme cellPoint; fields (p); probeLocations ((0 0 0)); }}
    volume {{ type volFieldValue; libs ("libfieldFunctionObjects.so"); writeControl timeStep;
              writeInterval 1; writeFields false; regionType all; operation volIntegrate;
              fields (alpha.water); }}
}}
""")
    write_numerics(case)
    _foam(f"{case}/constant/transportProperties", "dictionary", "transportProperties", f"""
phases (water air);
water {{ transportModel Newtonian; nu {WATER['viscosity'] / WATER['density']:.6g}; rho {WATER['density']}; }}
air {{ transportModel Newtonian; nu {AIR['viscosity'] / AIR['density']:.6g}; rho {AIR['density']}; }}
sigma 0;
""")
    _foam(f"{case}/constant/turbulenceProperties", "dictionary", "turbulenceProperties",
          "simulationType laminar;\n")
    _foam(f"{case}/constant/g", "uniformDimensionedVectorField", "g",
          "dimensions [0 1 -2 0 0 0 0];\nvalue (0 0 0);\n")
    _foam(f"{case}/0/p_rgh", "volScalarField", "p_rgh", """
dimensions [1 -1 -2 0 0 0 0]; internalField uniform 0;
boundaryField { outer { type totalPressure; p0 uniform 0; } frontAndBack { type empty; } }
""")
    return dz


def _read_list(path, vector):
    """internalField of an ASCII OpenFOAM field (nonuniform List or uniform)."""
    txt = open(path).read()
    m = re.search(r"internalField\s+nonuniform\s+List<\w+>\s*(\d+)\s*\(", txt)
    if not m:
        raise RuntimeError(f"{path}: no nonuniform internalField")
    n = int(m.group(1))
    body = txt[m.end():]
    if vector:
        vals = np.array(re.findall(r"\(([^()]*)\)", body[:body.index("\n)")])[:n], dtype=object)
        return np.array([list(map(float, s.split())) for s in vals])
    return np.array(body[:body.index("\n)")].split()[:n], float)


def write_initial(case, centres):
    """alpha = 1 in the square |x|, |y| < L/2 (cell faces lie on its edges), u = alpha (omega y,
    -omega x) (scenes.build_patch, paper eq. 19)."""
    x, y = centres[:, 0], centres[:, 1]
    alpha = ((np.abs(x) < LENGTH / 2) & (np.abs(y) < LENGTH / 2)).astype(float)
    u = np.stack([alpha * OMEGA * y, -alpha * OMEGA * x, 0 * x], 1)
    n = len(x)
    _foam(f"{case}/0/alpha.water", "volScalarField", "alpha.water",
          "dimensions [0 0 0 0 0 0 0];\ninternalField nonuniform List<scalar> %d\n(\n%s\n);\n" % (
              n, "\n".join(f"{a:g}" for a in alpha))
          + "boundaryField { outer { type inletOutlet; inletValue uniform 0; value uniform 0; }"
            " frontAndBack { type empty; } }\n")
    _foam(f"{case}/0/U", "volVectorField", "U",
          "dimensions [0 1 -1 0 0 0 0];\ninternalField nonuniform List<vector> %d\n(\n%s\n);\n" % (
              n, "\n".join(f"({a:.10g} {b:.10g} 0)" for a, b, _ in u))
          + "boundaryField { outer { type pressureInletOutletVelocity; value uniform (0 0 0); }"
            " frontAndBack { type empty; } }\n")


def version():
    try:
        return "OpenFOAM v1912; Debian package openfoam " + subprocess.run(
            ["dpkg-query", "-W", "-f", "${Version}", "openfoam"], capture_output=True, text=True,
            timeout=30).stdout.strip()
    except OSError as e:
        return f"unknown ({e})"


def run(h, out=None, t_end=0.5, contour_every=0.05, work=None, keep=False, nice=5):
    for exe in ("blockMesh", "postProcess", "interFoam"):
        if shutil.which(exe) is None:
            raise RuntimeError(f"{exe} not found (apt-get install openfoam)")
    case = work or tempfile.mkdtemp(prefix="openfoam_swirl2d_")
    dz = write_case(case, h, t_end, contour_every)
    env = dict(os.environ, WM_PROJECT_DIR=os.environ.get("WM_PROJECT_DIR", "/usr/share/openfoam"))
    pre = ["nice", "-n", str(nice)] if nice else []

    def sh(*cmd):
        p = subprocess.run(pre + list(cmd), cwd=case, capture_output=True, text=True, env=env)
        with open(os.path.join(case, f"log.{cmd[0]}"), "w") as f:
            f.write(p.stdout + p.stderr)
        if p.returncode != 0 or "FOAM FATAL" in p.stdout + p.stderr:
            raise RuntimeError(f"{cmd[0]} failed in {case}:\n{(p.stdout + p.stderr)[-2000:]}")

    sh("blockMesh")
    sh("postProcess", "-func", "writeCellCentres", "-time", "0")
    centres = _read_list(os.path.join(case, "0", "C"), vector=True)
    write_initial(case, centres)
    t0 = time.time()
    sh("interFoam")
    wall = time.time() - t0
    log = open(os.path.join(case, "log.interFoam")).read()
    steps = len(re.findall(r"^Time = ", log, re.M))
    pr = np.loadtxt(glob.glob(os.path.join(case, "postProcessing", "centre", "*", "p"))[0], comments="#", ndmin=2)
    vol = np.loadtxt(glob.glob(os.path.join(case, "postProcessing", "volume", "*", "volFieldValue.dat"))[0],
                     comments="#", ndmin=2)
    vol = np.concatenate([[[0.0, 1.0 * LENGTH**2]], vol[:, :2] / [1.0, dz]])   # t = 0: the square
    contours, skipped = {}, []
    inner = (np.abs(centres[:, 0]) < FINE) & (np.abs(centres[:, 1]) < FINE)
    for d in sorted(glob.glob(os.path.join(case, "[0-9]*")), key=lambda p: float(os.path.basename(p))):
        t = float(os.path.basename(d))
        a = _read_list(os.path.join(d, "alpha.water"), vector=False)
        if a[~inner].max(initial=0) > 1e-3:      # liquid in the graded cells: not on the lattice
            skipped.append(t)
            continue
        grid, lo, _ = lattice_field(centres[inner, :2], a[inner], h, np.array([-FINE, -FINE]))
        contours[round(t, 9)] = iso_points(grid, lo, h)
    cmd = "blockMesh; postProcess -func writeCellCentres -time 0; (0/U, 0/alpha.water from Python); interFoam"
    prov = {
        "solver": "openfoam interFoam", "version": version(), "case": "swirl2d",
        "description": "swirling square L = 1 m, omega = 10/s, no gravity", "dimension": 2,
        "cell_size_m": h, "mesh": f"{2 * grading(h)[0] + grading(h)[1]}^2 cells, uniform h in "
                                   f"|x|,|y| < {FINE} m, growth {GROWTH} out to {OUTER} m",
        "t_end": t_end, "command": cmd, "generator": f"scripts/vof/openfoam.py --cell {h}",
        "wall_time_s": round(wall, 2), "steps": steps, "water": WATER, "air": AIR,
        "surface_tension": 0.0, "gravity": 0.0, "probe": [0.0, 0.0], "contour_every_s": contour_every,
        "contour_times_skipped": skipped,
        "coordinates": "scene coordinates of mpsjax/scenes.py",
        "notes": "p probed at (0,0) with cellPoint interpolation; maxCo = maxAlphaCo = 0.5; "
                 "outer boundary totalPressure p0 = 0; contours only while all liquid is in the "
                 "uniform block (others listed in contour_times_skipped)",
    }
    if out:
        write_reference(out, pr[:, :2], vol, contours, prov)
    if not keep:
        shutil.rmtree(case, ignore_errors=True)
    return prov


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", type=float, required=True, help="uniform cell size h [m] near the patch")
    ap.add_argument("--t-end", type=float, default=0.5)
    ap.add_argument("--contour-every", type=float, default=0.05)
    ap.add_argument("--out", default=None)
    ap.add_argument("--work", default=None)
    ap.add_argument("--keep", action="store_true")
    a = ap.parse_args(argv)
    prov = run(a.cell, a.out, a.t_end, a.contour_every, a.work, a.keep)
    print(json.dumps({k: prov[k] for k in ("cell_size_m", "mesh", "wall_time_s", "steps")}))


if __name__ == "__main__":
    main()
