"""The forced jet (issue 16 part 3): run a jet config with ``inflow.perturbation`` (default
configs/jet3d_forced.yaml) and compare its break-up with the linear estimate.

Estimate (``references.forced_jet_breakup_length``): a = the nozzle's area-equivalent radius
w/sqrt(pi) (3D; a square nozzle of side w), k a = 2 pi f a/U, omega from Rayleigh's dispersion
relation (and Weber's viscous correction), L_b = (U/omega) ln(4 omega/(eps0 k U)).  Measured
from probes.csv: the first detachment (first row with n_droplets > 0) and the intact length
there (``breakup_length``), the mean / min / max of breakup_length after it, and the droplet
count and sizes at the end.  Prints a markdown table (docs/two_phase.md, "The forced jet").

    python scripts/forced_jet.py --out /tmp/forced_jet            # runs the config (minutes)
    python scripts/forced_jet.py --out /tmp/forced_jet --reuse    # only the table of a run
    python scripts/forced_jet.py --set fluid.viscosity=1e-5 --out /tmp/forced_jet_nu
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
from pathlib import Path

import numpy as np

import mpsjax
from mpsjax import io as mio
from mpsjax.plotting import read_probes
from mpsjax.references import forced_jet_breakup_length

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "jet3d_forced.yaml"


def estimate(cfg):
    """(dict of the linear theory's numbers) of a resolved forced-jet config (3D)."""
    g, fl = cfg["geometry"], cfg["fluid"]
    per = cfg["inflow"]["perturbation"]
    u, w = float(g["velocity"]), float(g["width"])
    a = w / math.sqrt(math.pi)              # area-equivalent radius of the square opening
    ka = 2 * math.pi * per["frequency"] * a / u
    sig, rho, nu = fl["surface_tension"], fl["density"], fl["viscosity"]
    lb0, om0 = forced_jet_breakup_length(u, a, ka, per["amplitude"], sig, rho)
    lb, om = forced_jet_breakup_length(u, a, ka, per["amplitude"], sig, rho, nu)
    return {"a": a, "ka": ka, "weber": rho * u * u * a / sig, "ohnesorge": nu * rho / math.sqrt(
        rho * sig * a), "omega_inviscid": om0, "L_b_inviscid": lb0, "omega": om, "L_b": lb,
        "wavelength": u / per["frequency"], "t_c": math.sqrt(rho * a ** 3 / sig)}


def measure(rows):
    """(dict) break-up numbers of a run's probe rows."""
    t, nd = rows["time"], rows["n_droplets"]
    out = {"t_end": float(t[-1]), "n_droplets_end": float(nd[-1]),
           "n_satellites_end": float(rows["n_satellites"][-1]),
           "d_mean_end": float(rows["droplet_diameter_mean"][-1]),
           "d_max_end": float(rows["droplet_diameter_max"][-1]),
           "penetration_end": float(rows["penetration"][-1])}
    hit = np.nonzero(nd > 0)[0]
    if len(hit):
        i = int(hit[0])
        after = rows["breakup_length"][i:]
        out.update(t_first=float(t[i]), L_first=float(rows["breakup_length"][i]),
                   L_mean=float(np.mean(after)), L_min=float(np.min(after)),
                   L_max=float(np.max(after)), n_droplets_max=float(np.max(nd)))
    return out


def surface_tension_commit():
    """The commit of mpsjax/surface_tension.py the run used (the curvature model)."""
    try:
        return subprocess.run(["git", "log", "-1", "--format=%h %cs", "--",
                               "mpsjax/surface_tension.py"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def table(cfg, est, got, summary):
    mm = 1e3
    print(f"forced jet: U = {cfg['geometry']['velocity']} m/s, w = {cfg['geometry']['width']} m, "
          f"a = {est['a'] * mm:.3f} mm, l0 = {cfg['particles']['spacing']} m "
          f"(a/l0 = {est['a'] / cfg['particles']['spacing']:.2f}), We = {est['weber']:.2f}, "
          f"Oh = {est['ohnesorge']:.3g}, eps0 = {cfg['inflow']['perturbation']['amplitude']}, "
          f"f = {cfg['inflow']['perturbation']['frequency']} Hz, ka = {est['ka']:.3f}, "
          f"lambda = {est['wavelength'] * mm:.2f} mm, t_c = {est['t_c']:.3g} s")
    print(f"status {summary['status']} ({summary['reason']}), {summary['steps']} steps, "
          f"{summary['wall_time_s']:.0f} s wall + {summary['compile_time_s']:.0f} s compile; "
          f"surface tension model at {surface_tension_commit()}")
    print("| quantity | value |\n|---|---|")
    print(f"| omega (inviscid / Weber viscous) [1/s] | {est['omega_inviscid']:.1f} / "
          f"{est['omega']:.1f} |")
    print(f"| L_b estimate (inviscid / viscous) [mm] | {est['L_b_inviscid'] * mm:.2f} / "
          f"{est['L_b'] * mm:.2f} |")
    if "t_first" not in got:
        print(f"| first detachment | none by t = {got['t_end']:.3g} s (penetration "
              f"{got['penetration_end'] * mm:.2f} mm) |")
        return
    print(f"| first detachment: t [ms], intact length [mm] | {got['t_first'] * 1e3:.3f}, "
          f"{got['L_first'] * mm:.2f} |")
    print(f"| breakup_length after it: mean / min / max [mm] | {got['L_mean'] * mm:.2f} / "
          f"{got['L_min'] * mm:.2f} / {got['L_max'] * mm:.2f} |")
    print(f"| mean / L_b (viscous estimate) | {got['L_mean'] / est['L_b']:.2f} |")
    print(f"| first / L_b (viscous estimate) | {got['L_first'] / est['L_b']:.2f} |")
    print(f"| at t_end = {got['t_end'] * 1e3:.2f} ms: n_droplets, n_satellites | "
          f"{got['n_droplets_end']:.0f}, {got['n_satellites_end']:.0f} (max n_droplets "
          f"{got['n_droplets_max']:.0f}) |")
    print(f"| droplet diameter mean / max at t_end [mm] | {got['d_mean_end'] * mm:.3f} / "
          f"{got['d_max_end'] * mm:.3f} |")


def snapshots_figure(out: Path, spacing, path, every=1):
    """The mid-plane (|z| < l0) fluid particles of the run's snapshots, coloured by B (0 surface,
    -1 inside), one panel per snapshot (every ``every``-th): the break-up as the paper's Fig. 14."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    entries = mio.read_pvd(out / "particles.pvd")[::every]
    box = mpsjax.load_config(out / "config.yaml")["geometry"]
    fig, axes = plt.subplots(len(entries), 1, figsize=(10, 1.9 * len(entries)), squeeze=False)
    for ax, (t, name) in zip(axes[:, 0], entries):
        pos, f = mio.read_particles(out / name)
        m = (f["kind"] == 0) & (np.abs(pos[:, 2]) < spacing)
        ax.scatter(pos[m, 0] * 1e3, pos[m, 1] * 1e3, c=f["B"][m], s=1.5, cmap="coolwarm",
                   vmin=-1, vmax=0)
        ax.set_xlim(-0.3, box["box_length"] * 1e3)
        ax.set_ylim(-0.8, 0.8)
        ax.set_aspect("equal")
        ax.set_ylabel(f"{t * 1e3:.1f} ms", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("x [mm] (nozzle exit at 0); |z| < l0, colour B: red surface, blue inside")
    fig.tight_layout()
    mio.save_figure(fig, path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--out", required=True, help="run directory")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--reuse", action="store_true", help="table of an existing run in --out")
    ap.add_argument("--figure", help="write the snapshots' mid-plane particles to this PNG")
    ap.add_argument("--every", type=int, default=1, help="every n-th snapshot in --figure")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if not args.reuse:
        mpsjax.run(mpsjax.load_config(args.config, overrides=args.set), out)
    cfg = mpsjax.load_config(out / "config.yaml")
    table(cfg, estimate(cfg), measure(read_probes(out)),
          json.loads((out / "summary.json").read_text()))
    if args.figure:
        snapshots_figure(out, cfg["particles"]["spacing"], args.figure, args.every)


if __name__ == "__main__":
    main()
