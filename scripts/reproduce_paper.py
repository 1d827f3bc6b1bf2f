#!/usr/bin/env python
"""Regenerate the paper's comparisons (Feng, Huang, Lian, Water 2021, sec. 4) as figures.

    .venv/bin/python scripts/reproduce_paper.py [--figs 1,2,3,4,5,6,8,9,10,11] [--quick]
        [--t-end-2d 0.5] [--t-end-10mm 0.5] [--t-end-3d 0.5] [--t-end-extrude 1.0] [--plot-only]

Figures go to docs/figures/fig<N>_*.png; every simulation is cached under runs/reproduce/
(<key>.npz: the probe rows and particle snapshots; <key>.json: status, wall time, ...), so a
rerun only redraws.  A cached run is reused when its scene, case, spacing and t_end match.
``--quick`` doubles the spacings and cuts every t_end to 0.1 s (a smoke test of the pipeline).
The numbers the figures show are written to runs/reproduce/numbers.md.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
CACHE = os.path.join(ROOT, "runs", "reproduce")
FIGS = os.path.join(ROOT, "docs", "figures")
NAMES = {"case1": "MPS-HS-HL-ECS-GC-OK", "case2": "MPS-HS-HL-ECS-GC-BK", "case3": "MPS-IL-GM-BK",
         "case4": "MPS-HS-HL-ECS-GC-BK-AC", "case5": "MPS-HS-HL-ECS-GC-OK-AC"}
EXACT_P0 = {"swirl2d": -0.14734, "swirl3d": -0.11243}   # p_centre(0) / (rho omega^2 L^2), method notes
SNAP_DT = {"swirl2d": 0.1, "swirl3d": 0.05, "hydrostatic2d": 0.25, "extrude3d": 0.25}
SNAP_FIELDS = ("position", "pressure", "velocity", "flag", "kind", "number_density")


def key_of(scene, case, spacing, t_end):
    return f"{scene}_{case}_{spacing * 1000:g}mm_t{t_end:g}"


def run_cached(scene, case, spacing, t_end, log):
    """Run (or load from runs/reproduce/) one simulation; returns (meta, rows, snapshots)."""
    key = key_of(scene, case, spacing, t_end)
    npz, js = os.path.join(CACHE, key + ".npz"), os.path.join(CACHE, key + ".json")
    if not (os.path.exists(npz) and os.path.exists(js)):
        import mpsjax
        from mpsjax.effects import paper_effects
        cfg = mpsjax.load_config(os.path.join(ROOT, "configs", f"{scene}.yaml"),
                                 [f"scheme={case}", f"particles.spacing={spacing}", f"time.t_end={t_end}"])
        cfg["effects"] = paper_effects(cfg["effects"])   # swirl3d.yaml also ships 'collision'
        times = tuple(float(t) for t in np.arange(SNAP_DT[scene], t_end - 1e-9, SNAP_DT[scene]))
        snaps = {}

        def keep(state, k=None):
            act = np.asarray(state.active)
            snaps[round(float(state.time), 6)] = {f: np.asarray(getattr(state, f))[act] for f in SNAP_FIELDS}

        b = mpsjax.build(cfg)
        keep(b.state)
        t0 = time.time()
        res = mpsjax.simulate(b, output_times=times, on_output=keep)
        keep(res.state)
        meta = {"key": key, "scene": scene, "case": case, "scheme": NAMES.get(case, case),
                "spacing": spacing, "t_end": t_end, "status": res.status, "reason": res.reason,
                "t_reached": float(res.state.time), "steps": int(res.steps),
                "wall_time_s": float(res.wall_time_s), "compile_time_s": float(res.compile_time_s),
                "total_time_s": time.time() - t0, "n_fluid": int(np.sum(np.asarray(res.state.fluid))),
                "density": float(cfg["fluid"]["density"]), "omega": float(cfg["geometry"].get("omega", 0.0)),
                "length": float(cfg["geometry"].get("length", 0.0)), "snap_times": sorted(snaps)}
        arrays = {f"rows_{k}": np.asarray(v) for k, v in res.rows.items()}
        for i, t in enumerate(sorted(snaps)):
            arrays.update({f"snap{i}_{f}": v for f, v in snaps[t].items()})
        os.makedirs(CACHE, exist_ok=True)
        np.savez_compressed(npz, **arrays)
        with open(js, "w") as f:
            json.dump(meta, f, indent=1)
        log(f"ran {key}: {res.status} at t = {meta['t_reached']:.4f} s, wall {meta['wall_time_s']:.1f} s "
            f"(+ compile {meta['compile_time_s']:.1f} s), {meta['steps']} steps")
    with open(js) as f:
        meta = json.load(f)
    z = np.load(npz)
    rows = {k[5:]: z[k] for k in z.files if k.startswith("rows_")}
    snaps = {t: {f: z[f"snap{i}_{f}"] for f in SNAP_FIELDS} for i, t in enumerate(meta["snap_times"])}
    return meta, rows, snaps


def snapshot_at(snaps, t):
    """The snapshot at time t, or the last one before it (a run that diverged earlier)."""
    ts = [s for s in sorted(snaps) if s <= t + 1e-6]
    return ts[-1], snaps[ts[-1]]


def refs_of(scene, t=None):
    """Shipped VOF references of a scene (finest first), optionally only those reaching t."""
    from mpsjax import references
    out = [references.load(n) for n in references.names()]
    out = [r for r in out if r.provenance["case"] == scene and (t is None or r.pressure_centre[-1, 0] >= t - 1e-9)]
    return sorted(out, key=lambda r: r.provenance["cell_size_m"])


def status_text(m):
    return "completed" if m["status"] == "completed" else f"diverged at {m['t_reached']:.3f} s"


def scatter(ax, snap, field="pressure", axes=(0, 1), sel=None, vmin=None, vmax=None, s=3, cmap="viridis"):
    fluid = snap["kind"] == 0
    m = fluid if sel is None else fluid & sel
    pos = snap["position"][m]
    val = snap[field][m] if field != "speed" else np.linalg.norm(snap["velocity"][m], axis=1)
    sc = ax.scatter(pos[:, axes[0]], pos[:, axes[1]], c=val, s=s, cmap=cmap, vmin=vmin, vmax=vmax, lw=0)
    if np.any(~fluid):
        w = snap["position"][~fluid]
        ax.scatter(w[:, axes[0]], w[:, axes[1]], c="0.6", s=s, lw=0)
    ax.set_aspect("equal")
    return sc


class Reproduce:
    def __init__(self, a):
        self.a, self.lines = a, []
        q = a.quick
        self.l2d = [0.1, 0.05, 0.025] if q else [0.05, 0.025, 0.01]
        self.l25 = self.l2d[1]
        self.l3d = 0.1 if q else 0.05
        self.lh = 0.01 if q else 0.005
        cap = (lambda t: min(t, 0.1)) if q else (lambda t: t)
        self.t2d, self.t10 = cap(a.t_end_2d), cap(a.t_end_10mm)
        self.t3d, self.tex, self.th = cap(a.t_end_3d), cap(a.t_end_extrude), cap(1.0)
        self.t3d4 = cap(a.t_end_3d_case4 or a.t_end_3d)

    def log(self, s):
        print(s, flush=True)

    def md(self, s=""):
        self.lines.append(s)

    def run(self, *args):
        if self.a.plot_only:
            key = key_of(*args)
            if not os.path.exists(os.path.join(CACHE, key + ".json")):
                raise SystemExit(f"--plot-only: no cached run {key}")
        return run_cached(*args, self.log)

    def save(self, fig, name):
        os.makedirs(FIGS, exist_ok=True)
        path = os.path.join(FIGS, name + ("_quick" if self.a.quick else "") + ".png")
        fig.savefig(path, dpi=100)
        import matplotlib.pyplot as plt
        plt.close(fig)
        self.log(f"wrote {os.path.relpath(path, ROOT)}")

    # --- Fig. 1/2: four 2D cases at l0 = 25 mm --------------------------------------------------
    def fig12(self):
        import matplotlib.pyplot as plt
        cases = ["case1", "case2", "case4", "case5"]
        runs = {c: self.run("swirl2d", c, self.l25, self.t2d) for c in cases}
        scale = {c: m["density"] * m["omega"] ** 2 * m["length"] ** 2 for c, (m, _, _) in runs.items()}
        fig, axes = plt.subplots(1, 4, figsize=(17, 4.4))
        t_show = min(0.2, self.t2d)
        for ax, c in zip(axes, cases):
            m, _, snaps = runs[c]
            ts, snap = snapshot_at(snaps, t_show)
            sc = scatter(ax, snap, vmin=-0.16 * scale[c], vmax=0.0)
            ax.set(title=f"{c} {NAMES[c]}\nt = {ts:.3f} s ({status_text(m)})", xlim=(-1.3, 1.3), ylim=(-1.3, 1.3))
            ax.title.set_fontsize(8)
        fig.colorbar(sc, ax=axes, label="pressure [Pa]", shrink=0.8)
        fig.suptitle(f"Fig. 1: 2D swirling square, l0 = {self.l25 * 1000:g} mm, particles at t = {t_show:g} s "
                     "(or the last state before divergence)")
        self.save(fig, "fig1_swirl2d_states")
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.4))
        for c in cases:
            m, rows, _ = runs[c]
            w = m["omega"]
            a1.plot(rows["time"] * w, rows["p_centre"] / scale[c], lw=1, label=c)
            a2.plot(rows["time"] * w, rows["n_ratio_centre"], lw=1, label=c)
        self._vof_p(a1, "swirl2d", scale["case5"], runs["case5"][0]["omega"])
        a1.axhline(EXACT_P0["swirl2d"], color="k", ls=":", lw=0.8, label="exact p(0)")
        a1.set(xlabel="t ω", ylabel="p_centre / (ρ ω² L²)", title="(a) centre pressure", ylim=(-0.3, 0.1))
        a2.set(xlabel="t ω", ylabel="n / n0 (centre particle)", title="(b) particle number density")
        for ax in (a1, a2):
            ax.legend(fontsize=7), ax.grid(alpha=0.3)
        fig.suptitle(f"Fig. 2: 2D swirl, l0 = {self.l25 * 1000:g} mm")
        self.save(fig, "fig2_swirl2d_histories")
        self.md(f"### Fig. 1/2 — 2D swirl, l0 = {self.l25 * 1000:g} mm, t_end = {self.t2d:g} s")
        self.md()
        self.md("| case | scheme | status | wall [s] | compile [s] | p(0) / exact | p(0.1) [Pa] | VOF p(0.1) [Pa] "
                "| n/n0 range to t_reached |")
        self.md("|---|---|---|---|---|---|---|---|---|")
        ref = refs_of("swirl2d", 0.1)[0]
        for c in cases:
            m, rows, _ = runs[c]
            t, p = rows["time"], rows["p_centre"]
            k = min(int(np.searchsorted(t, 0.1 - 1e-9)), len(t) - 1)
            self.md(f"| {c} | {NAMES[c]} | {status_text(m)} | {m['wall_time_s']:.1f} | {m['compile_time_s']:.1f} "
                    f"| {p[0] / (EXACT_P0['swirl2d'] * scale[c]):.3f} | {p[k]:.0f} "
                    f"| {np.interp(t[k], *ref.pressure_centre.T):.0f} ({ref.name}) "
                    f"| {rows['n_ratio_centre'].min():.3f}–{rows['n_ratio_centre'].max():.3f} |")
        self.md()

    def _vof_p(self, ax, scene, scale, omega):
        for r in refs_of(scene):
            pc = r.pressure_centre
            ax.plot(pc[:, 0] * omega, pc[:, 1] / scale, "--", lw=1, label=f"VOF {r.name}")

    # --- Fig. 3/4: Case 5 at three spacings vs VOF ----------------------------------------------
    def fig34(self):
        import matplotlib.pyplot as plt
        from mpsjax import metrics
        runs = {l: self.run("swirl2d", "case5", l, self.t10 if l == min(self.l2d) else self.t2d) for l in self.l2d}
        times = [t for t in (0.1, 0.2, 0.3, 0.4, 0.5) if t <= self.t2d + 1e-9]
        fig, axes = plt.subplots(len(runs), len(times), figsize=(3.6 * len(times), 3.5 * len(runs)), squeeze=False)
        dist = {}
        for i, (l, (m, rows, snaps)) in enumerate(runs.items()):
            for j, t in enumerate(times):
                ax = axes[i, j]
                ax.set(xlim=(-1.4, 1.4), ylim=(-1.4, 1.4))
                ax.set_aspect("equal")
                ax.set_title(f"l0 = {l * 1000:g} mm, t = {t:g} s", fontsize=8)
                refs = [r for r in refs_of("swirl2d", t)]
                for r in refs[::-1]:
                    try:
                        c = r.contour(t)
                    except ValueError:
                        continue
                    ax.plot(c[:, 0], c[:, 1], ".", ms=1.2, zorder=3, label=f"{r.name} α=0.5")
                if t > m["t_reached"] + 1e-6 or not any(abs(s - t) < 1e-6 for s in snaps):
                    ax.text(0, 0, "not run" if m["t_end"] < t - 1e-9 else status_text(m), ha="center", fontsize=8)
                    continue
                snap = snaps[[s for s in snaps if abs(s - t) < 1e-6][0]]
                fl = snap["kind"] == 0
                ax.plot(snap["position"][fl, 0], snap["position"][fl, 1], ".", color="0.3", ms=1 if l < 0.02 else 2, zorder=1)
                with_c = [r for r in refs if any(abs(tc - t) < 1e-6 for tc in r.contours)]
                for ref in [r for r in with_c if r.provenance["cell_size_m"] == with_c[0].provenance["cell_size_m"]]:
                    sp = snap["position"][fl & (snap["flag"] == 0)]   # finest references at t, each solver
                    d = metrics.surface_distances(sp, ref.contour(t), link=1.5 * ref.provenance["cell_size_m"])
                    dist[(l, t, ref.name)] = (float(d.mean() / l), float(np.percentile(d, 95) / l),
                                              float(np.mean(d <= 2 * l)),
                                              f"{ref.name} ({ref.provenance['cell_size_m'] * 1000:g})")
                if i == 0 and j == 0:
                    ax.legend(fontsize=6, markerscale=5, loc="lower left")
        fig.suptitle("Fig. 3: Case 5 (MPS-HS-HL-ECS-GC-OK-AC) particles (grey) vs VOF α = 0.5 contours")
        fig.tight_layout()
        self.save(fig, "fig3_case5_vs_vof")
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.4))
        m0 = runs[self.l2d[0]][0]
        scale = m0["density"] * m0["omega"] ** 2 * m0["length"] ** 2
        for l, (m, rows, _) in runs.items():
            a1.plot(rows["time"] * m["omega"], rows["p_centre"] / scale, lw=1, label=f"case5 l0 = {l * 1000:g} mm")
            a2.plot(rows["time"] * m["omega"], rows["n_ratio_centre"], lw=1, label=f"l0 = {l * 1000:g} mm")
        self._vof_p(a1, "swirl2d", scale, m0["omega"])
        a1.axhline(EXACT_P0["swirl2d"], color="k", ls=":", lw=0.8, label="exact p(0)")
        a1.set(xlabel="t ω", ylabel="p_centre / (ρ ω² L²)", title="(a) centre pressure", ylim=(-0.3, 0.1))
        a2.set(xlabel="t ω", ylabel="n / n0 (centre particle)", title="(b) particle number density")
        for ax in (a1, a2):
            ax.legend(fontsize=7), ax.grid(alpha=0.3)
        fig.suptitle("Fig. 4: Case 5 at three spacings")
        self.save(fig, "fig4_case5_spacings")
        self.md(f"### Fig. 3/4 — Case 5 at {', '.join(f'{l * 1000:g}' for l in self.l2d)} mm")
        self.md()
        self.md("| l0 [mm] | t_end [s] | particles | status | wall [s] | p L2 err vs finest VOF to 0.1 s "
                "| p(0.1) MPS / VOF [Pa] | std n/n0 (centre) |")
        self.md("|---|---|---|---|---|---|---|---|")
        ref = refs_of("swirl2d", 0.1)[0]
        for l, (m, rows, _) in runs.items():
            t, p = rows["time"], rows["p_centre"]
            e = float(metrics.pressure_history_error(t, p, *ref.pressure_centre.T,
                                                     window=(float(ref.pressure_centre[0, 0]), 0.1)))
            k = min(int(np.searchsorted(t, 0.1 - 1e-9)), len(t) - 1)
            self.md(f"| {l * 1000:g} | {m['t_end']:g} | {m['n_fluid']} | {status_text(m)} | {m['wall_time_s']:.1f} "
                    f"| {e:.1%} ({ref.name}) | {p[k]:.0f} / {np.interp(t[k], *ref.pressure_centre.T):.0f} "
                    f"| {np.std(rows['n_ratio_centre']):.3f} |")
        self.md()
        self.md("Free-surface particles vs the finest VOF references (each solver) with a contour at t (distance to the contour's segments):")
        self.md()
        self.md("| l0 [mm] | t [s] | reference (cell [mm]) | mean [l0] | mean [mm] | p95 [l0] | within 2 l0 |")
        self.md("|---|---|---|---|---|---|---|")
        for (l, t, _), (mn, p95, w, rn) in sorted(dist.items(), key=lambda kv: (-kv[0][0], kv[0][1], kv[0][2])):
            self.md(f"| {l * 1000:g} | {t:g} | {rn} | {mn:.2f} | {mn * l * 1000:.1f} | {p95:.2f} | {w:.1%} |")
        self.md()

    # --- Fig. 5/6: hydrostatic tank --------------------------------------------------------------
    def fig56(self):
        import matplotlib.pyplot as plt
        m, rows, snaps = self.run("hydrostatic2d", "case4", self.lh, self.th)
        exact = 1000.0 * 9.8 * 0.2              # rho g H (paper sec. 4.1.3)
        ts = sorted(snaps)
        show = [t for t in ts if t > 0][-4:]          # t = 0 is before the first pressure solve
        fig, axes = plt.subplots(1, len(show), figsize=(3.6 * len(show), 3.6))
        for ax, t in zip(np.atleast_1d(axes), show):
            sc = scatter(ax, snaps[t], vmin=0, vmax=exact * 1.1, s=4, cmap="jet")
            ax.set_title(f"t = {t:g} s", fontsize=9)
        fig.colorbar(sc, ax=axes, label="pressure [Pa]", shrink=0.8)
        fig.suptitle(f"Fig. 5: hydrostatic tank, H = 0.2 m, l0 = {self.lh * 1000:g} mm, Case 4 (grey: walls)")
        self.save(fig, "fig5_hydrostatic_field")
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(rows["time"], rows["p_bottom"], lw=0.4, alpha=0.6, label="MPS case4 (bottom centre)")
        nav = max(1, int(0.05 / np.median(np.diff(rows["time"]))))
        ax.plot(rows["time"][nav - 1:], np.convolve(rows["p_bottom"], np.ones(nav) / nav, "valid"), "b", lw=1.5,
                label=f"MPS running mean over {nav} steps")
        for r in refs_of("hydrostatic2d"):
            ax.plot(*r.pressure_centre.T, "--", label=f"VOF {r.name}")
        ax.axhline(exact, color="k", lw=1, label="ρ g H = 1960 Pa")
        ax.set(xlabel="t [s]", ylabel="bottom pressure [Pa]", title="Fig. 6: pressure at the measuring point",
               ylim=(0, 2 * exact))
        ax.legend(fontsize=8), ax.grid(alpha=0.3)
        self.save(fig, "fig6_hydrostatic_bottom")
        t, p = rows["time"], rows["p_bottom"]
        late = t >= 0.5 * t[-1]
        self.md(f"### Fig. 5/6 — hydrostatic tank, l0 = {self.lh * 1000:g} mm, t_end = {self.th:g} s")
        self.md()
        self.md(f"Case 4, {status_text(m)}, {m['n_fluid']} fluid particles, {m['steps']} steps, wall "
                f"{m['wall_time_s']:.1f} s: bottom pressure averaged over {t[-1] / 2:g}–{t[-1]:g} s = "
                f"{p[late].mean():.1f} Pa ({p[late].mean() / exact - 1:+.1%} vs ρgH = {exact:.0f} Pa), "
                f"standard deviation {p[late].std():.0f} Pa.")
        self.md()

    # --- Fig. 8/9/10: 3D swirling cube -----------------------------------------------------------
    def fig8910(self, figs):
        import matplotlib.pyplot as plt
        from mpsjax import metrics
        cases = ["case1", "case2", "case3", "case4"] if figs & {8, 9} else ["case4"]
        runs = {c: self.run("swirl3d", c, self.l3d, self.t3d4 if c == "case4" else self.t3d) for c in cases}
        m4 = runs["case4"][0]
        scale = m4["density"] * m4["omega"] ** 2 * m4["length"] ** 2
        if figs & {8, 9}:
            fig = plt.figure(figsize=(17, 4.6))
            for i, c in enumerate(cases):
                m, _, snaps = runs[c]
                t = max(snaps)
                snap = snaps[t]
                ax = fig.add_subplot(1, 4, i + 1, projection="3d")
                fl = snap["kind"] == 0
                pos, sp = snap["position"][fl], np.linalg.norm(snap["velocity"][fl], axis=1)
                r = max(1.5, float(np.percentile(np.abs(pos[:, :2]), 99.5)))   # 0.5 % outliers clipped
                keep = np.all(np.abs(pos) <= [r, r, r], axis=1)
                ax.scatter(*pos[keep].T, c=np.minimum(sp[keep], 15), s=1, cmap="viridis", vmin=0, vmax=15)
                ax.set(xlim=(-r, r), ylim=(-r, r), zlim=(-r, r))
                ax.set_title(f"{c} {NAMES[c]}\nt = {t:.3f} s ({status_text(m)})", fontsize=8)
            fig.suptitle(f"Fig. 8: 3D swirling cube, l0 = {self.l3d * 1000:g} mm, last state (colour: speed, "
                         "0–15 m/s; particles beyond the 99.5th percentile of |x|, |y| left out)")
            self.save(fig, "fig8_swirl3d_states")
            fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.4))
            for c in cases:
                m, rows, _ = runs[c]
                a1.plot(rows["time"] * m["omega"], rows["p_centre"] / scale, lw=1, label=f"{c} ({status_text(m)})")
                a2.plot(rows["time"] * m["omega"], rows["n_ratio_centre"], lw=1, label=c)
            self._vof_p(a1, "swirl3d", scale, m4["omega"])
            a1.axhline(EXACT_P0["swirl3d"], color="k", ls=":", lw=0.8, label="exact p(0)")
            a1.set(xlabel="t ω", ylabel="p_centre / (ρ ω² L²)", title="(a) centre pressure", ylim=(-0.4, 0.4))
            a2.set(xlabel="t ω", ylabel="n / n0 (centre particle)", title="(b) particle number density",
                   ylim=(0, 2))
            for ax in (a1, a2):
                ax.legend(fontsize=7), ax.grid(alpha=0.3)
            fig.suptitle(f"Fig. 9: 3D swirl, l0 = {self.l3d * 1000:g} mm")
            self.save(fig, "fig9_swirl3d_histories")
            self.md(f"### Fig. 8/9 — 3D swirl, l0 = {self.l3d * 1000:g} mm, t_end = {self.t3d:g} s "
                    f"(Case 4: {self.t3d4:g} s)")
            self.md()
            self.md("| case | scheme | status | reason | steps | wall [s] | p(0) / exact | n/n0 range |")
            self.md("|---|---|---|---|---|---|---|---|")
            for c in cases:
                m, rows, _ = runs[c]
                self.md(f"| {c} | {NAMES[c]} | {status_text(m)} | {m['reason'] or '–'} | {m['steps']} "
                        f"| {m['wall_time_s']:.1f} | {rows['p_centre'][0] / (EXACT_P0['swirl3d'] * scale):.3f} "
                        f"| {rows['n_ratio_centre'].min():.2f}–{rows['n_ratio_centre'].max():.2f} |")
            self.md()
        if 10 in figs:
            m, rows, snaps = runs["case4"]
            ref = refs_of("swirl3d")[0]
            t_ref = max(ref.contours)
            times = [t for t in sorted(snaps) if 0 < t <= t_ref + 1e-6 or t == max(snaps)]
            fig, axes = plt.subplots(2, len(times), figsize=(3.6 * len(times), 7), squeeze=False)
            h = ref.provenance["cell_size_m"]
            self.md(f"### Fig. 10 — 3D Case 4 vs VOF ({ref.name}, cell {h * 1000:g} mm)")
            self.md()
            self.md("| t [s] | surface particles | mean dist [l0] | p95 [l0] | within 2 l0 |")
            self.md("|---|---|---|---|---|")
            for j, t in enumerate(times):
                snap = snaps[t]
                fl = snap["kind"] == 0
                try:
                    c = ref.contour(t)
                except ValueError:
                    c = None
                for i, (ax_pair, normal) in enumerate((((0, 1), 2), ((0, 2), 1))):
                    ax = axes[i, j]
                    sel = fl & (np.abs(snap["position"][:, normal]) < 0.5 * self.l3d + 1e-9)
                    p = snap["position"][sel]
                    if c is not None:
                        cs = c[np.abs(c[:, normal]) < 0.5 * h + 1e-9]
                        ax.plot(cs[:, ax_pair[0]], cs[:, ax_pair[1]], ".", color="0.5", ms=2, label="VOF α=0.5")
                    ax.plot(p[:, ax_pair[0]], p[:, ax_pair[1]], "r.", ms=2, label="MPS case4")
                    ax.set(xlim=(-1.4, 1.4), ylim=(-1.4, 1.4) if i == 0 else (-0.9, 0.9),
                           xlabel="xyz"[ax_pair[0]], ylabel="xyz"[ax_pair[1]])
                    ax.set_aspect("equal")
                    ax.set_title(f"t = {t:g} s, slice {'xyz'[normal]} ≈ 0", fontsize=8)
                if c is not None:
                    sp = snap["position"][fl & (snap["flag"] == 0)]
                    d = metrics.surface_distances(sp, c) / self.l3d
                    self.md(f"| {t:g} | {len(sp)} | {d.mean():.2f} | {np.percentile(d, 95):.2f} | {np.mean(d <= 2):.1%} |")
            axes[0, 0].legend(fontsize=7, markerscale=4)
            fig.suptitle(f"Fig. 10: 3D Case 4 (l0 = {self.l3d * 1000:g} mm) vs VOF, mid-plane slices")
            fig.tight_layout()
            self.save(fig, "fig10_swirl3d_case4_vs_vof")
            self.md()

    # --- Fig. 11: extruding cube -----------------------------------------------------------------
    def fig11(self):
        import matplotlib.pyplot as plt
        m, rows, snaps = self.run("extrude3d", "case4", self.l3d, self.tex)
        times = sorted(snaps)
        fig, axes = plt.subplots(1, len(times), figsize=(3.3 * len(times), 3.6), squeeze=False)
        pm = max(float(np.percentile(np.abs(snaps[t]["pressure"]), 99)) for t in times[1:] or times) or 1.0
        for ax, t in zip(axes[0], times):
            snap = snaps[t]
            sel = np.abs(snap["position"][:, 1]) < 0.5 * self.l3d + 1e-9
            sc = scatter(ax, snap, "pressure", axes=(0, 2), sel=sel, s=6, vmin=-pm, vmax=pm, cmap="coolwarm")
            ax.set(xlim=(-1.2, 1.2), ylim=(-1.2, 1.2), xlabel="x", ylabel="z")
            ax.set_title(f"t = {t:g} s", fontsize=9)
        fig.colorbar(sc, ax=axes, label="pressure [Pa]", shrink=0.8)
        fig.suptitle(f"Fig. 11: extruding cube, Case 4, l0 = {self.l3d * 1000:g} mm, slice y ≈ 0 "
                     f"({status_text(m)}; no VOF reference)")
        self.save(fig, "fig11_extrude3d")
        self.md(f"### Fig. 11 — extruding cube, Case 4, l0 = {self.l3d * 1000:g} mm, t_end = {self.tex:g} s")
        self.md()
        w = rows.get("u_max")
        self.md(f"{status_text(m)}, {m['n_fluid']} particles, {m['steps']} steps, wall {m['wall_time_s']:.1f} s"
                + (f", max speed over the run {np.max(w):.3f} m/s" if w is not None else "")
                + (f", max |p| {np.max(rows['p_abs_max']):.0f} Pa" if "p_abs_max" in rows else "") + ".")
        self.md()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--figs", default="1,2,3,4,5,6,8,9,10,11", help="comma-separated paper figure numbers")
    ap.add_argument("--quick", action="store_true", help="coarse spacings, t_end <= 0.1 s")
    ap.add_argument("--t-end-2d", type=float, default=0.5)
    ap.add_argument("--t-end-10mm", type=float, default=0.5, help="t_end of the finest 2D spacing (Fig. 3/4)")
    ap.add_argument("--t-end-3d", type=float, default=0.5)
    ap.add_argument("--t-end-3d-case4", type=float, default=None, help="t_end of 3D Case 4 (default: --t-end-3d)")
    ap.add_argument("--t-end-extrude", type=float, default=1.0)
    ap.add_argument("--plot-only", action="store_true", help="only redraw from cached runs")
    a = ap.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    figs = {int(f) for f in a.figs.split(",") if f.strip()}
    bad = figs - {1, 2, 3, 4, 5, 6, 8, 9, 10, 11}
    if bad:
        raise SystemExit(f"--figs: no such figure {sorted(bad)} (choose from 1-6, 8-11)")
    r = Reproduce(a)
    t0 = time.time()
    if figs & {1, 2}:
        r.fig12()
    if figs & {3, 4}:
        r.fig34()
    if figs & {5, 6}:
        r.fig56()
    if figs & {8, 9, 10}:
        r.fig8910(figs)
    if 11 in figs:
        r.fig11()
    os.makedirs(CACHE, exist_ok=True)
    out = os.path.join(CACHE, "numbers" + ("_quick" if a.quick else "") + f"_figs{'-'.join(map(str, sorted(figs)))}.md")
    with open(out, "w") as f:
        f.write("\n".join(r.lines) + "\n")
    print(f"wrote {os.path.relpath(out, ROOT)} ({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
