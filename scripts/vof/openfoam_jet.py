#!/usr/bin/env python
"""OpenFOAM interFoam (algebraic VOF, MULES) reference for the liquid jets ``jet2d`` (a 2D sheet)
and ``jet3d`` (a square jet), and their comparison with an mpsjax run (the paper's Fig. 14).

Case (scene coordinates of ``scenes.build_jet``: nozzle exit plane x = 0, jet along +x, centred
on y = 0; all sizes, speeds and fluid properties read from ``configs/jet2d.yaml``): the gas box
0 < x < box_length, |y| < box_height / 2; three blockMesh blocks stacked in y so that the opening
|y| < width / 2 of the exit plane is its own ``inlet`` patch (water, plug velocity u); the rest of
x = 0 is the nozzle plate (no-slip wall; in jet2d the gas faces upstream of the exit beside the
opening are solid); x = box_length is an open outlet (totalPressure p0 = 0,
pressureInletOutletVelocity, inletOutlet alpha); y = +-box_height / 2 are walls or open outlets
as jet2d's ``gas.boundaries`` across the jet (``wall`` / ``outflow``; the older default,
a periodic jet axis with walls across, gives walls).  One cell in z (front/back empty), uniform
square cells h.  The box starts with still air.  jet3d (``--config configs/jet3d.yaml``): the
same in 3D, 3 x 3 blocks in y and z, the square |y|, |z| < width / 2 the inlet, the four sides
y, z = +-box_height / 2 walls or outlets; ``--box-length`` cuts the box along x (cubic cells h).

    python scripts/vof/openfoam_jet.py run --cell 1.25e-5 --out mpsjax/data/jet2d_openfoam_h12
    python scripts/vof/openfoam_jet.py compare jet2d_openfoam_h12 /tmp/jet2d --png docs/figures/jet2d_vs_vof.png
    python scripts/vof/openfoam_jet.py spread
    python scripts/vof/openfoam_jet.py run --config configs/jet3d.yaml --cell 5e-5 --box-length 1.5e-3 \
        --write-every 1e-5 --contour-every 1e-5 --out mpsjax/data/jet3d_openfoam_h50

Reference extras beyond the common layout (scripts/vof/extract.py): ``series.csv`` holds
``penetration`` (furthest alpha = 0.5 crossing from the exit plane along x), ``n_droplets``
(connected alpha > 0.5 regions not attached to the inlet) and ``droplet_area`` (their total
liquid area; 3D: volume) at every field write; ``regions.csv`` lists every detached region (time, area,
centroid); ``pressure_centre.csv`` is p at ``provenance.probe`` on the jet axis.
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
from extract import iso_points, lattice_field, write_reference
from openfoam import _foam, _read_list, version, write_numerics

CONFIG = os.path.join(ROOT, "configs", "jet2d.yaml")
SCENES = ("jet2d", "jet3d")
SIDES = {2: "y = +-box_height/2", 3: "y, z = +-box_height/2"}


@dataclasses.dataclass(frozen=True)
class Jet:
    """The jet2d / jet3d set-up (SI units; nu kinematic)."""
    width: float
    velocity: float
    box_length: float
    box_height: float
    rho_l: float
    nu_l: float
    rho_g: float
    nu_g: float
    sigma: float
    t_end: float
    output_every: float
    l0: float
    lateral: str = "wall"        # sides across the jet: 'wall' or 'outflow' (gas_boundaries[1:])
    dim: int = 2                 # 2: jet2d (one cell in z, empty), 3: jet3d (square opening)

    def as_dict(self):
        return dataclasses.asdict(self)


def jet_from_config(path=CONFIG, box_length=None):
    """The jet2d / jet3d set-up of a config file (defaults of its scene filled in); ``box_length``
    cuts the box along x (3D: to what the jet reaches by t_end)."""
    sys.path.insert(0, ROOT)
    from mpsjax.api import load_config
    from mpsjax.scenes import SCENES as SCENES_
    cfg = load_config(path)
    if cfg["scene"] not in SCENES:
        raise ValueError(f"{path}: scene is {cfg['scene']!r}, this generator is for {' / '.join(SCENES)}")
    sc = SCENES_[cfg["scene"]]
    g = sc.geom(cfg)
    bnd = list(cfg["gas"]["boundaries"] or ["periodic"] + ["wall"] * (sc.dim - 1))
    if len(set(bnd[1:])) != 1 or bnd[1] not in ("wall", "outflow"):
        raise ValueError(f"{path}: gas.boundaries across the jet is {bnd[1:]!r}; the VOF case "
                         "has all 'wall' or all 'outflow' sides")
    if box_length is not None and not 0 < box_length <= g["box_length"]:
        raise ValueError(f"box_length {box_length} must be in (0, geometry.box_length = {g['box_length']}]")
    return Jet(width=g["width"], velocity=g["velocity"],
               box_length=g["box_length"] if box_length is None else box_length,
               box_height=g["box_height"], rho_l=cfg["fluid"]["density"],
               nu_l=cfg["fluid"]["viscosity"], rho_g=cfg["gas"]["density"], nu_g=cfg["gas"]["viscosity"],
               sigma=cfg["fluid"]["surface_tension"], t_end=float(sc.setting(cfg, "time.t_end")),
               output_every=float(cfg["output"]["interval"]),
               l0=float(sc.setting(cfg, "particles.spacing")), lateral=bnd[1], dim=sc.dim)


def _cells(length, h, what):
    n = length / h
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ValueError(f"--cell {h}: the {what} ({length} m) must be a whole number of cells")
    return round(n)


def mesh_layout(jet, h):
    """Cells along x and in the three blocks across (beside the opening, the opening, beside;
    the same in y and, in 3D, z)."""
    side = 0.5 * (jet.box_height - jet.width)
    return (_cells(jet.box_length, h, "box length"),
            (_cells(side, h, "wall beside the opening"), _cells(jet.width, h, "opening"),
             _cells(side, h, "wall beside the opening")))


def write_case(case, jet, h, t_end, write_every, probe):
    """The interFoam case in ``case``: blockMesh blocks 3 (y) x 1 (z, one empty cell) in 2D,
    3 x 3 in 3D, the middle block's x = 0 face the inlet.  Returns the depth (dz in 2D, 1 in 3D)
    that turns the volume integral into the liquid area / volume."""
    nx, nys = mesh_layout(jet, h)
    L, H, w = jet.box_length, jet.box_height, jet.width
    ys = (-H / 2, -w / 2, w / 2, H / 2)
    three = jet.dim == 3
    zs = ys if three else (-h / 2, h / 2)
    nzb = 3 if three else 1                        # blocks along z
    # vertex (ix, iy, iz) -> index (iz * 4 + iy) * 2 + ix
    verts = " ".join(f"({x:.10g} {y:.10g} {z:.10g})" for z in zs for y in ys for x in (0.0, L))

    def v(ix, iy, iz):
        return (iz * 4 + iy) * 2 + ix

    def hexv(b, c):   # hex of block (b, c) (between y levels b, b + 1 and z levels c, c + 1)
        return [v(0, b, c), v(1, b, c), v(1, b + 1, c), v(0, b + 1, c),
                v(0, b, c + 1), v(1, b, c + 1), v(1, b + 1, c + 1), v(0, b + 1, c + 1)]

    def face(b, c, which):    # block faces as in openfoam.py: x-, x+, y-, y+, z-, z+
        p = hexv(b, c)
        k = {"x-": (0, 4, 7, 3), "x+": (1, 2, 6, 5), "y-": (0, 1, 5, 4), "y+": (3, 7, 6, 2),
             "z-": (0, 3, 2, 1), "z+": (4, 5, 6, 7)}[which]
        return "(" + " ".join(str(p[i]) for i in k) + ")"

    bl = [(b, c) for c in range(nzb) for b in range(3)]
    mid = (1, 1 if three else 0)
    sides = [face(0, c, "y-") for c in range(nzb)] + [face(2, c, "y+") for c in range(nzb)]
    if three:
        sides += [face(b, 0, "z-") for b in range(3)] + [face(b, 2, "z+") for b in range(3)]
    open_sides, wall_sides = (sides, []) if jet.lateral == "outflow" else ([], sides)
    outlet = [face(*b, "x+") for b in bl] + open_sides
    walls = [face(*b, "x-") for b in bl if b != mid] + wall_sides
    front = "" if three else (f"    frontAndBack {{ type empty; faces "
                              f"({' '.join(face(b, 0, s) for b in range(3) for s in ('z-', 'z+'))}); }}\n")
    blocks = "\n".join(f"    hex ({' '.join(map(str, hexv(b, c)))}) ({nx} {nys[b]} {nys[c] if three else 1}) "
                       "simpleGrading (1 1 1)" for b, c in bl)
    _foam(f"{case}/system/blockMeshDict", "dictionary", "blockMeshDict", f"""
convertToMeters 1;
vertices ({verts});
blocks
(
{blocks}
);
boundary
(
    inlet {{ type patch; faces ({face(*mid, 'x-')}); }}
    outlet {{ type patch; faces ({' '.join(outlet)}); }}
    walls {{ type wall; faces ({' '.join(walls)}); }}
{front});
""")
    _foam(f"{case}/system/controlDict", "dictionary", "controlDict", f"""
application interFoam; startFrom startTime; startTime 0; stopAt endTime; endTime {t_end:.10g};
deltaT 1e-9; writeControl adjustable; writeInterval {write_every:.10g}; purgeWrite 0;
writeFormat ascii; writePrecision 8; writeCompression off; timeFormat general; timePrecision 8;
runTimeModifiable no; adjustTimeStep yes; maxCo 0.5; maxAlphaCo 0.5; maxDeltaT 1e-6;
functions
{{
    probe {{ type probes; libs ("libsampling.so"); writeControl timeStep; writeInterval 1;
             interpolationScheme cellPoint; fields (p); probeLocations (({probe[0]:.10g} {probe[1]:.10g} 0)); }}
    volume {{ type volFieldValue; libs ("libfieldFunctionObjects.so"); writeControl timeStep;
              writeInterval 1; writeFields false; regionType all; operation volIntegrate;
              fields (alpha.water); }}
}}
""")
    write_numerics(case)   # damBreak-tutorial schemes, interface compression cAlpha 1
    _foam(f"{case}/constant/transportProperties", "dictionary", "transportProperties", f"""
phases (water air);
water {{ transportModel Newtonian; nu {jet.nu_l:.6g}; rho {jet.rho_l:.6g}; }}
air {{ transportModel Newtonian; nu {jet.nu_g:.6g}; rho {jet.rho_g:.6g}; }}
sigma {jet.sigma:.6g};
""")
    _foam(f"{case}/constant/turbulenceProperties", "dictionary", "turbulenceProperties",
          "simulationType laminar;\n")
    _foam(f"{case}/constant/g", "uniformDimensionedVectorField", "g",
          "dimensions [0 1 -2 0 0 0 0];\nvalue (0 0 0);\n")
    empty = "" if three else "frontAndBack { type empty; }"
    _foam(f"{case}/0/p_rgh", "volScalarField", "p_rgh", f"""
dimensions [1 -1 -2 0 0 0 0]; internalField uniform 0;
boundaryField {{ inlet {{ type fixedFluxPressure; value uniform 0; }}
                walls {{ type fixedFluxPressure; value uniform 0; }}
                outlet {{ type totalPressure; p0 uniform 0; value uniform 0; }} {empty} }}
""")
    _foam(f"{case}/0/U", "volVectorField", "U", f"""
dimensions [0 1 -1 0 0 0 0]; internalField uniform (0 0 0);
boundaryField {{ inlet {{ type fixedValue; value uniform ({jet.velocity:.10g} 0 0); }}
                walls {{ type noSlip; }}
                outlet {{ type pressureInletOutletVelocity; value uniform (0 0 0); }} {empty} }}
""")
    _foam(f"{case}/0/alpha.water", "volScalarField", "alpha.water", f"""
dimensions [0 0 0 0 0 0 0]; internalField uniform 0;
boundaryField {{ inlet {{ type fixedValue; value uniform 1; }}
                walls {{ type zeroGradient; }}
                outlet {{ type inletOutlet; inletValue uniform 0; value uniform 0; }} {empty} }}
""")
    return 1.0 if three else h


def regions(grid, lo, h, level=0.5):
    """Connected regions of cells with alpha > level (face-connected) on the cell-centred lattice
    ``grid`` (x first; lowest corner centre ``lo``; 2D or 3D).  The region(s) touching the first
    x layer are the jet attached to the inlet; the others are detached.  Returns (N, 1 + d) rows
    (area / volume = sum of alpha h^d over the region's cells, alpha-weighted centroid) of the
    detached regions, largest first."""
    from scipy import ndimage
    g = np.nan_to_num(grid, nan=0.0)
    lab, n = ndimage.label(g > level)
    attached = set(np.unique(lab[0])) - {0}
    rows = []
    for k in range(1, n + 1):
        if k in attached:
            continue
        m = lab == k
        a = g[m]
        idx = np.argwhere(m)
        centroid = lo + (a[:, None] * idx).sum(0) / a.sum() * h
        rows.append([a.sum() * h ** grid.ndim, *centroid])
    rows.sort(key=lambda r: -r[0])
    return np.array(rows, float).reshape(-1, 1 + grid.ndim)


def penetration(contour, exit_x=0.0):
    """Furthest alpha = 0.5 crossing from the exit plane along the jet axis (0 with no liquid)."""
    return float(max(contour[:, 0].max() - exit_x, 0.0)) if len(contour) else 0.0


def run(h, out=None, t_end=None, write_every=1e-6, contour_every=None, config=CONFIG, work=None,
        keep=False, nice=5, box_length=None):
    """Write, run and extract the case of ``config`` (jet2d or jet3d) at cell size ``h``; returns
    the provenance (and writes the reference folder ``out`` if given)."""
    for exe in ("blockMesh", "postProcess", "interFoam"):
        if shutil.which(exe) is None:
            raise RuntimeError(f"{exe} not found (apt-get install openfoam)")
    jet = jet_from_config(config, box_length)
    d = jet.dim
    case_name = f"jet{d}d"
    t_end = jet.t_end if t_end is None else t_end
    contour_every = jet.output_every if contour_every is None else contour_every
    k = contour_every / write_every
    if abs(k - round(k)) > 1e-6:
        raise ValueError(f"contour_every {contour_every} must be a multiple of write_every {write_every}")
    probe = (0.5 * jet.width, 0.0)       # on the jet axis, half an opening downstream of the exit
    case = work or tempfile.mkdtemp(prefix=f"openfoam_{case_name}_")
    dz = write_case(case, jet, h, t_end, write_every, probe)
    env = dict(os.environ, WM_PROJECT_DIR=os.environ.get("WM_PROJECT_DIR", "/usr/share/openfoam"))
    pre = ["nice", "-n", str(nice)] if nice else []

    def sh(*cmd):
        p = subprocess.run(pre + list(cmd), check=False, cwd=case, capture_output=True, text=True, env=env)
        with open(os.path.join(case, f"log.{cmd[0]}"), "w") as f:
            f.write(p.stdout + p.stderr)
        if p.returncode != 0 or "FOAM FATAL" in p.stdout + p.stderr:
            raise RuntimeError(f"{cmd[0]} failed in {case}:\n{(p.stdout + p.stderr)[-2000:]}")

    sh("blockMesh")
    sh("postProcess", "-func", "writeCellCentres", "-time", "0")
    centres = _read_list(os.path.join(case, "0", "C"), vector=True)[:, :d]
    t0 = time.time()
    sh("interFoam")
    wall = time.time() - t0
    with open(os.path.join(case, "log.interFoam")) as f:
        steps = len(re.findall(r"^Time = ", f.read(), re.MULTILINE))
    pr = np.loadtxt(glob.glob(os.path.join(case, "postProcessing", "probe", "*", "p"))[0], comments="#", ndmin=2)
    vol = np.loadtxt(glob.glob(os.path.join(case, "postProcessing", "volume", "*", "volFieldValue.dat"))[0],
                     comments="#", ndmin=2)
    vol = np.concatenate([[[0.0, 0.0]], vol[:, :2] / [1.0, dz]])        # t = 0: no liquid in the box
    origin = np.array([0.0] + [-0.5 * jet.box_height] * (d - 1))
    contours, empty, series, region_rows = {}, [], [], []
    for tdir in sorted(glob.glob(os.path.join(case, "[0-9]*")), key=lambda p: float(os.path.basename(p))):
        t = round(float(os.path.basename(tdir)), 12)
        if t == 0:
            series.append([0.0, 0.0, 0.0, 0.0])
            empty.append(0.0)
            continue
        a = _read_list(os.path.join(tdir, "alpha.water"), vector=False)
        grid, lo, off = lattice_field(centres, a, h, origin)
        if len(off) or np.isnan(grid).any():
            raise RuntimeError(f"t = {t}: cells off the uniform lattice (mesh is not uniform h = {h})")
        iso = iso_points(grid, lo, h)
        reg = regions(grid, lo, h)
        series.append([t, penetration(iso), len(reg), reg[:, 0].sum() if len(reg) else 0.0])
        region_rows += [[t, *r] for r in reg]
        if abs(t / contour_every - round(t / contour_every)) < 1e-6:
            if len(iso):
                contours[round(t, 9)] = iso
            else:
                empty.append(t)
    series = np.array(series)
    cmd = ("blockMesh; postProcess -func writeCellCentres -time 0; interFoam "
           "(uniform initial fields, inflow through the inlet patch)")
    nx, nys = mesh_layout(jet, h)
    prov = {
        "solver": "openfoam interFoam", "version": version(), "case": case_name,
        "description": ((f"2D liquid sheet {jet.width} m wide" if d == 2 else
                         f"3D square jet {jet.width} x {jet.width} m") +
                        f" entering at {jet.velocity} m/s through the nozzle exit plane x = 0 into "
                        f"still air ({os.path.relpath(config, ROOT)})"),
        "dimension": d, "cell_size_m": h,
        "mesh": f"{nx} x {sum(nys)}" + (f" x {sum(nys)}" if d == 3 else "") +
                f" uniform cells ({nys[0]} + {nys[1]} + {nys[2]} across" + (" in y and z, 3 x 3" if d == 3
                else ", three") + " blocks, the middle one's x = 0 face the inlet)",
        "box": [[0.0, jet.box_length]] + [[-0.5 * jet.box_height, 0.5 * jet.box_height]] * (d - 1),
        "t_end": t_end, "command": cmd,
        "generator": (f"scripts/vof/openfoam_jet.py run --config {os.path.relpath(config, ROOT)} --cell {h:g} "
                      f"--t-end {t_end:g} --write-every {write_every:g} --contour-every {contour_every:g}" +
                      (f" --box-length {box_length:g}" if box_length is not None else "")),
        "wall_time_s": round(wall, 2), "steps": steps, "setup": jet.as_dict(),
        "water": {"density": jet.rho_l, "viscosity": jet.rho_l * jet.nu_l},
        "air": {"density": jet.rho_g, "viscosity": jet.rho_g * jet.nu_g},
        "surface_tension": jet.sigma, "gravity": 0.0, "probe": list(probe),
        "inflow": {"velocity": jet.velocity, "width": jet.width, "exit_x": 0.0,
                   ("area_rate_m2_per_s" if d == 2 else "volume_rate_m3_per_s"):
                   jet.velocity * jet.width ** (d - 1)},
        "contour_every_s": contour_every, "series_every_s": write_every,
        "contour_times_empty": empty,
        "coordinates": "scene coordinates of mpsjax/scenes.build_jet (exit plane x = 0, axis y = 0)",
        "boundaries": ("inlet: U = (u 0 0), alpha 1, fixedFluxPressure; walls (nozzle plate x = 0 beside "
                       "the opening" + (", " + SIDES[d] if jet.lateral == "wall" else "") +
                       "): noSlip, zeroGradient alpha, fixedFluxPressure; outlet (x = box_length" +
                       (", " + SIDES[d] if jet.lateral == "outflow" else "") +
                       "): totalPressure p0 = 0, pressureInletOutletVelocity, inletOutlet alpha"),
        "notes": ("maxCo = maxAlphaCo = 0.5; damBreak schemes; pressure_centre is p at the probe on the "
                  "jet axis (cellPoint); series: penetration = max x of the alpha = 0.5 crossings, "
                  "n_droplets / droplet_area = face-connected alpha > 0.5 cell regions not touching "
                  "the first cell layer; regions.csv lists them (time, area (3D: volume), centroid)" +
                  (f"; box cut to x < {jet.box_length:g} m along the jet (what it reaches by t_end)"
                   if box_length is not None else "")),
    }
    if out:
        names = ("penetration", "n_droplets", "droplet_area")
        write_reference(out, pr[:, :2], vol, contours, prov,
                        series={n: series[:, [0, i + 1]] for i, n in enumerate(names)})
        np.savetxt(os.path.join(out, "regions.csv"), np.array(region_rows, float).reshape(-1, 2 + d),
                   delimiter=",", header="time,area," + ",".join("xyz"[:d]), comments="", fmt="%.9g")
    if not keep:
        shutil.rmtree(case, ignore_errors=True)
    return prov


def _snapshots(run_dir, dim=2):
    """{time: (points (M, dim), fields)} of an mpsjax run directory's particle snapshots."""
    from mpsjax import io as mio
    out = {}
    for t, f in mio.read_pvd(os.path.join(run_dir, "particles.pvd")):
        pts, fields = mio.read_particles(os.path.join(run_dir, f))
        out[t] = (pts[:, :dim], fields)
    return out


def _probes(run_dir):
    with open(os.path.join(run_dir, "probes.csv")) as f:
        head = f.readline().strip().split(",")
    data = np.loadtxt(os.path.join(run_dir, "probes.csv"), delimiter=",", skiprows=1, ndmin=2)
    return {k: data[:, i] for i, k in enumerate(head)}


def compare(ref, run_dir, png=None):
    """Side by side: an mpsjax jet2d / jet3d run (``mpsjax run configs/jet2d.yaml --out run_dir``)
    and a jet reference of the same scene (name or folder).  At every time with both a particle snapshot and a VOF
    contour: penetration MPS (probe, max x + l0/2) and VOF (max x of the 0.5 crossings) against
    u t; free-surface particles (fluid, B = 0, downstream of the exit x > 0) to the VOF contour
    (``metrics.surface_distance`` with segments of 1.5 cells, mean/max in l0); liquid area
    downstream of the exit (MPS: fluid particles with x > 0 times l0^d; VOF: volume.csv; a
    volume in 3D); detached droplets (MPS probe n_droplets, VOF series); largest half-width of
    the liquid, max |y| (3D: max(|y|, |z|)), the tip rim (MPS: particle centres + l0/2).  Returns the rows (dicts); with
    ``png``, a Fig. 14-style figure (MPS particles over the VOF contour at each time, and
    penetration / (u t) over time)."""
    sys.path.insert(0, ROOT)
    from mpsjax import metrics, references
    r = references.load_path(ref) if os.path.isdir(str(ref)) else references.load(ref)
    jet = Jet(**r.provenance["setup"])
    h = r.provenance["cell_size_m"]
    d = jet.dim
    snaps = _snapshots(run_dir, d)
    probes = _probes(run_dir)
    rows = []
    for t, (pts, f) in sorted(snaps.items()):
        tk = [c for c in r.contours if abs(c - t) < 1e-9]
        if not tk:
            continue
        c = r.contours[tk[0]]
        fluid = f["kind"] == 0
        surf = fluid & (f["B"] == 0) & (pts[:, 0] > 0)
        mean, mx = metrics.surface_distance(pts[surf], c, jet.l0, link=1.5 * h)
        k = int(np.argmin(np.abs(probes["time"] - t)))
        pen_vof = np.interp(t, *r.series["penetration"].T)
        rows.append({
            "t": t, "dim": d, "ut": jet.velocity * t, "pen_mps": float(probes["penetration"][k]),
            "pen_vof": float(pen_vof), "surf_mean_l0": mean, "surf_max_l0": mx,
            "n_surface": int(surf.sum()),
            "area_mps": float((fluid & (pts[:, 0] > 0)).sum() * jet.l0 ** d),
            "area_vof": float(np.interp(t, *r.volume.T)),
            # every detached body, as the VOF counts every region (issue 16 split the MPS count
            # into n_droplets, at least one nozzle layer, and n_satellites)
            "drops_mps": int(probes["n_droplets"][k] + (probes["n_satellites"][k]
                                                        if "n_satellites" in probes else 0)),
            "drops_vof": int(np.interp(t, *r.series["n_droplets"].T)),
            "half_width_mps": float(np.abs(pts[fluid & (pts[:, 0] > 0), 1:]).max() + 0.5 * jet.l0),
            "half_width_vof": float(np.abs(c[:, 1:]).max()),
        })
    if not rows:
        raise ValueError(f"no common times between {run_dir} snapshots and the contours of {r.name}")
    if png:
        _figure(png, r, jet, snaps, probes, rows)
    return rows


def _figure(png, r, jet, snaps, probes, rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    step = -(-len(rows) // 5)                      # at most 5 snapshot panels, the last included
    rows = rows[::-1][::step][::-1]
    xmax = 1e3 * max(w["pen_vof"] for w in rows) + 0.25
    n = len(rows)
    ncol = 2
    nrow = (n + 1 + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(10, 2.9 * nrow), squeeze=False)
    axes = axes.ravel()
    mm = 1e3
    for ax, row in zip(axes, rows):
        pts, f = snaps[row["t"]]
        kind, B = f["kind"], f["B"]
        c = r.contour(row["t"])
        if jet.dim == 3:        # the centre plane: particles and VOF points with |z| < l0
            sl = np.abs(pts[:, 2]) < jet.l0
            pts, kind, B = pts[sl], kind[sl], B[sl]
            c = c[np.abs(c[:, 2]) < jet.l0]
        for sel, col, lab in ((kind > 0, "0.6", "MPS wall / dummy"),
                              ((kind == 0) & (B != 0), "tab:blue", "MPS inner"),
                              ((kind == 0) & (B == 0), "tab:red", "MPS free surface")):
            ax.plot(pts[sel, 0] * mm, pts[sel, 1] * mm, "o", ms=3, mfc=col, mec="none", label=lab)
        ax.plot(c[:, 0] * mm, c[:, 1] * mm, ".", ms=1.5, color="k", label="VOF alpha = 0.5")
        ax.set_xlim(-0.3, xmax)
        ax.set_ylim(-0.5, 0.5)
        ax.set_aspect("equal")
        ax.set_title(f"t = {row['t'] * 1e6:.0f} µs: surface distance mean {row['surf_mean_l0']:.2f}, "
                     f"max {row['surf_max_l0']:.2f} l0", fontsize=8)
        ax.set_xlabel("x [mm]", fontsize=7)
        ax.set_ylabel("y [mm]", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=6, loc="upper right", markerscale=1.5)
    ax = axes[n]
    t = probes["time"]
    ax.plot(t * 1e6, probes["penetration"] / (jet.velocity * t), label="MPS (mpsjax)")
    s = r.series["penetration"]
    ok = s[:, 0] > 0
    ax.plot(s[ok, 0] * 1e6, s[ok, 1] / (jet.velocity * s[ok, 0]), "k.-", ms=3,
            label=f"VOF (interFoam, {r.provenance['cell_size_m'] * 1e6:g} µm)")
    ax.set_xlabel("t [µs]", fontsize=7)
    ax.set_ylabel("penetration / (u t)", fontsize=7)
    ax.set_ylim(0.8, 1.1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.tick_params(labelsize=7)
    for ax in axes[n + 1:]:
        ax.set_visible(False)
    fig.suptitle(f"{r.provenance['case']}: MPS particles over the VOF alpha = 0.5 contour ({r.name})" +
                 (", centre slab |z| < l0" if jet.dim == 3 else ""), fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(png)), exist_ok=True)
    fig.savefig(png, dpi=130)
    plt.close(fig)


def table(rows):
    """Markdown table of ``compare`` rows."""
    out = [("| t [µs] | u t [mm] | penetration MPS [mm] | penetration VOF [mm] | surface distance mean / max [l0] "
            "| liquid area (3D: volume) x > 0 MPS / VOF [mm²; mm³] | max half-width MPS / VOF [mm] | droplets MPS / VOF |"),
           "|---|---|---|---|---|---|---|---|"]
    for w in rows:
        out.append(f"| {w['t'] * 1e6:.0f} | {w['ut'] * 1e3:.3f} | {w['pen_mps'] * 1e3:.3f} | {w['pen_vof'] * 1e3:.3f} "
                   f"| {w['surf_mean_l0']:.2f} / {w['surf_max_l0']:.2f} | {w['area_mps'] * 1e3 ** w['dim']:.4f} / "
                   f"{w['area_vof'] * 1e3 ** w['dim']:.4f} | {w['half_width_mps'] * 1e3:.3f} / {w['half_width_vof'] * 1e3:.3f} "
                   f"| {w['drops_mps']} / {w['drops_vof']} |")
    return "\n".join(out)


def spread(names=None, case="jet2d"):
    """The jet references against the finest one (their own uncertainty): at every common contour
    time, penetration of each and the distance of its alpha = 0.5 points to the finest one's
    contour (segments of 1.5 fine cells; mean / max in um).  Markdown table."""
    sys.path.insert(0, ROOT)
    from mpsjax import metrics, references
    names = names or [n for n in references.names() if references.load(n).provenance["case"] == case]
    refs = sorted((references.load(n) for n in names), key=lambda r: r.provenance["cell_size_m"])
    fine = refs[0]
    hf = fine.provenance["cell_size_m"]
    out = [(f"| reference | cell [um] | steps | wall [s] | t [us] | penetration [mm] | "
            f"surface distance to {fine.name} mean / max [um] | detached regions |"),
           "|---|---|---|---|---|---|---|---|"]
    for r in refs:
        p = r.provenance
        for t in sorted(r.contours):
            if not any(abs(t - c) < 1e-12 for c in fine.contours):
                continue
            pen = np.interp(t, *r.series["penetration"].T)
            nd = int(np.interp(t, *r.series["n_droplets"].T))
            d = "–" if r is fine else "{:.2f} / {:.2f}".format(*(
                1e6 * x for x in metrics.surface_distance(r.contour(t), fine.contour(t), 1.0, link=1.5 * hf)))
            out.append(f"| {r.name} | {p['cell_size_m'] * 1e6:g} | {p['steps']} | {p['wall_time_s']:.0f} "
                       f"| {t * 1e6:.0f} | {pen * 1e3:.4f} | {d} | {nd} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="write, run and extract the interFoam case")
    r.add_argument("--cell", type=float, required=True, help="uniform cell size h [m]")
    r.add_argument("--t-end", type=float, default=None, help="default: time.t_end of the config")
    r.add_argument("--write-every", type=float, default=1e-6, help="field writes (series) [s]")
    r.add_argument("--config", default=CONFIG, help="a jet2d or jet3d config (default configs/jet2d.yaml)")
    r.add_argument("--box-length", type=float, default=None, help="cut the box along x [m]")
    r.add_argument("--contour-every", type=float, default=None, help="default: output.interval")
    r.add_argument("--out", default=None)
    r.add_argument("--work", default=None)
    r.add_argument("--keep", action="store_true")
    c = sub.add_parser("compare", help="an mpsjax jet2d run against a jet reference")
    c.add_argument("reference", help="reference name (mpsjax/data) or folder")
    c.add_argument("run_dir", help="output folder of `mpsjax run configs/jet{2,3}d.yaml --out ...`")
    c.add_argument("--png", default=None)
    sp = sub.add_parser("spread", help="the shipped jet references against the finest one")
    sp.add_argument("names", nargs="*", help="reference names (default: all of --case)")
    sp.add_argument("--case", default="jet2d", choices=SCENES)
    a = ap.parse_args(argv)
    if a.cmd == "spread":
        print(spread(a.names, a.case))
    elif a.cmd == "run":
        prov = run(a.cell, a.out, a.t_end, a.write_every, a.contour_every, config=a.config, work=a.work,
                   keep=a.keep, box_length=a.box_length)
        print(json.dumps({k: prov[k] for k in ("cell_size_m", "mesh", "wall_time_s", "steps")}))
    else:
        print(table(compare(a.reference, a.run_dir, a.png)))


if __name__ == "__main__":
    main()
