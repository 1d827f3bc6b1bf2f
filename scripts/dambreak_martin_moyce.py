"""dambreak2d against Martin & Moyce (1952): surge front z/a against T = t sqrt(2 g / a).

Runs configs/dambreak2d.yaml (as shipped, or at the spacings given) to T = 2.6, prints a table
(T, z/a experiment, z/a MPS, error %) at the experiment's points and writes
docs/img/dambreak_martin_moyce.png.

    python scripts/dambreak_martin_moyce.py                    # shipped spacing
    python scripts/dambreak_martin_moyce.py --spacing 0.01 0.005
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import mpsjax
import mpsjax.api
from mpsjax.scenes import SCENES

ROOT = Path(__file__).resolve().parents[1]

# Martin & Moyce (1952), Phil. Trans. R. Soc. A 244, 312-324, Fig. 3, n^2 = 2, a = 2.25 in:
# (T, z/a) as tabulated in PySPH, pysph/examples/db_exp_data.py (mm_data_2); the first four
# are issue 13's criterion points, the rest (z/a > 4) lie beyond a 4a tank and are only drawn
MARTIN_MOYCE = np.array([
    (0.832, 1.217), (1.219, 1.474), (1.997, 2.292), (2.547, 2.995), (3.345, 4.134),
    (4.034, 4.944), (4.418, 5.881)])
N_CRITERION = 4
TOLERANCE = 0.10      # issue 13: within 10 %


def run(config, spacing=None, t_dimless=2.6):
    """(T, z/a, label, wall seconds, VOF (T, z/a, name) or None, a) of one run to T = t_dimless."""
    cfg = mpsjax.load_config(config)
    scene = SCENES[cfg["scene"]]
    a = scene.geom(cfg)["column_width"]
    g = float(np.linalg.norm(scene.setting(cfg, "gravity")))
    scale = np.sqrt(2 * g / a)                 # T = t sqrt(2 g / a) (Martin & Moyce 1952)
    over = [f"time.t_end={t_dimless / scale}"]
    if spacing is not None:
        over.append(f"particles.spacing={spacing}")
    cfg = mpsjax.load_config(config, overrides=over)
    b = mpsjax.build(cfg)
    t0 = time.time()
    r = mpsjax.simulate(b)
    wall = time.time() - t0
    if r.status != "completed":
        raise SystemExit(f"run stopped: {r.status} {r.reason}")
    n_fluid = int(np.sum(np.asarray(b.state.fluid)))
    label = f"MPS, l0 = {b.model.spacing * 1e3:g} mm ({n_fluid} fluid particles)"
    ref, ref_name = mpsjax.api.reference_probes(b)          # the shipped Gerris VOF run
    vof = None
    # the shipped VOF run has the shipped geometry: drawn only where the column is the same
    if "front" in ref and abs(ref["front"][1][0] - a) < 0.01 * a:
        tv, xv = ref["front"]   # only the samples before the water reaches the far wall
        keep = xv < 0.999 * scene.geom(cfg)["tank_length"]
        vof = (tv[keep] * scale, xv[keep] / a, ref_name)
    return np.asarray(r.rows["time"]) * scale, np.asarray(r.rows["front"]) / a, label, wall, vof, a


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "dambreak2d.yaml"))
    ap.add_argument("--spacing", type=float, nargs="*", default=[None],
                    help="particle spacings [m] (default: the config's)")
    ap.add_argument("--png", default=str(ROOT / "docs" / "img" / "dambreak_martin_moyce.png"))
    args = ap.parse_args(argv)
    runs = [run(args.config, s) for s in args.spacing]

    Te, ze = MARTIN_MOYCE[:N_CRITERION].T
    for T, z, label, wall, _, _ in runs:
        print(f"\n{label}, {wall:.0f} s wall")
        print(f"{'T':>6} {'z/a exp':>8} {'z/a MPS':>8} {'error':>8}")
        for Ti, zi in zip(Te, ze):
            zm = np.interp(Ti, T, z)
            print(f"{Ti:6.3f} {zi:8.3f} {zm:8.3f} {100 * (zm - zi) / zi:+7.1f} %")
    vof = runs[0][4]
    if vof is not None:   # sampled every 0.05 s (T = 0.495): linear interpolation, a rough guide
        print(f"\n{vof[2]} (front every 0.05 s, interpolated linearly)")
        for Ti, zi in zip(Te, ze):
            if Ti > vof[0][-1]:
                print(f"{Ti:6.3f} {zi:8.3f}      n/a (after its last sample before the wall)")
                continue
            zv = np.interp(Ti, vof[0], vof[1])
            print(f"{Ti:6.3f} {zi:8.3f} {zv:8.3f} {100 * (zv - zi) / zi:+7.1f} %")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for T, z, label, _, _, _ in runs:
        ax.plot(T, z, "-", label=label)
    if vof is not None:
        ax.plot(vof[0], vof[1], "s--", ms=4, color="0.5", label=f"VOF, {vof[2]}")
    ax.errorbar(Te, ze, yerr=TOLERANCE * ze, fmt="ko", capsize=3,
                label="Martin & Moyce (1952), n² = 2, a = 2.25 in (± 10 %)")
    ax.plot(*MARTIN_MOYCE[N_CRITERION:].T, "o", mfc="none", mec="k")
    ax.set(xlabel="T = t √(2g/a)", ylabel="z / a (surge front)", xlim=(0, 3.5), ylim=(0.8, 4.5),
           title=f"dambreak2d: column a × 2a, a = {runs[0][5]:g} m")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=130)
    print(f"\nwrote {args.png}")


if __name__ == "__main__":
    main()
