#!/usr/bin/env python
"""Pressure-solve benchmark (issue 15, part 3): CG iterations and time of one jitted fractional
step per preconditioner, on the same mid-run state of swirl3d Case 4 (float64).

    .venv/bin/python scripts/bench_pressure.py [--spacing 0.05] [--t 0.01] [--variants ...]
                                               [--repeat 3]

Runs the driver to ``--t``, then for each variant (``jacobi``, ``two_level:C`` with coarse cell
C l0, ``two_level:C:K`` with a coarse Chebyshev solve of degree K instead of the default) jits the step on that
state (``state.pressure`` is the previous step's pressure: the warm start the driver uses;
``--cold`` starts CG from 0) and prints CG iterations, best-of-``--repeat`` ms per step, ms of
the solve (the step minus the same step with CG stopped at 0 iterations), both in wall and in
process CPU time (steadier on a shared machine), and the number of aggregates.  One process per call: run the sizes in separate calls.
"""
import argparse
import dataclasses
import os
import sys
import time

import numpy as np


def _best(f, args, repeat):
    """(best wall s, best process CPU s, output) of ``f(*args)`` after a first call."""
    import jax
    out = jax.block_until_ready(f(*args))
    wall = cpu = float("inf")
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(f(*args))
        wall, cpu = min(wall, time.perf_counter() - t), min(cpu, time.process_time() - c)
    return wall, cpu, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--spacing", type=float, default=0.05)
    ap.add_argument("--t", type=float, default=0.01, help="time of the state the step starts from")
    ap.add_argument("--variants", default="jacobi,two_level:4,two_level:6,two_level:8")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cold", action="store_true", help="CG from p = 0 instead of the last pressure")
    ap.add_argument("--no-split", action="store_true",
                    help="skip the step without CG (no solve columns; half the time, for big N)")
    ap.add_argument("--set", action="append", default=[], help="extra config key=value")
    args = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    os.chdir(root)
    sys.path.insert(0, root)
    import jax
    import mpsjax
    from mpsjax import neighbors, pressure
    from mpsjax import step as mstep
    from mpsjax.api import system_of
    from mpsjax.state import DUMMY
    cfg = mpsjax.load_config("configs/swirl3d.yaml", overrides=[
        "scheme=MPS-HS-HL-ECS-GC-BK-AC", "effects=[]", "precision=float64",
        f"particles.spacing={args.spacing}",
        f"time.t_end={args.t}", *args.set])
    b = mpsjax.build(cfg)
    res = mpsjax.simulate(b)
    m, st = b.model, res.state
    if args.cold:
        st = st.replace(pressure=0.0 * st.pressure)
    dt = float(system_of(b)[1](b.params, st, 1e9)[0])
    nb = neighbors.allocate(st.position, st.active, m.r_search,
                            cfg["neighbors"]["skin"] * m.spacing, cfg["neighbors"]["capacity_factor"])
    n = int(st.active.sum())
    carriers = np.asarray(st.active) & (np.asarray(st.kind) != DUMMY)
    print(f"swirl3d Case 4 float64, l0 = {args.spacing}, {n} particles, state at t = {args.t} "
          f"({res.steps} steps, {res.cg_iterations_mean:.1f} CG it/step), dt = {dt:.3g}, "
          f"{'cold' if args.cold else 'warm'} start, {jax.device_count()} device(s)")
    print("| variant | aggregates | CG it | residual | wall ms/step | wall ms solve | CPU ms/step "
          "| CPU ms solve | wall, CPU / first |")
    print("|---|---|---|---|---|---|---|---|---|")
    base = None
    for v in args.variants.split(","):
        parts = v.split(":")
        mv = dataclasses.replace(m, preconditioner="jacobi")
        size = "-"
        if parts[0] != "jacobi":
            h, size, degree = pressure.coarse_grid(st.position, carriers, m.spacing,
                                                   float(parts[1]), m.re_lap)
            degree = degree if len(parts) < 3 else int(parts[2])
            mv = dataclasses.replace(m, preconditioner=parts[0], coarse_cell=h, coarse_size=size,
                                     coarse_degree=degree)
        full = jax.jit(lambda p, s, i, mv=mv: mstep.make_step(mv)(p, s, i, dt, nb.tight_capacity))
        no_cg = jax.jit(lambda p, s, i, mv=mv: mstep.make_step(
            dataclasses.replace(mv, cg_max_iterations=0))(p, s, i, dt, nb.tight_capacity)[0].pressure)
        t_step, c_step, (_, info) = _best(full, (b.params, st, nb.idx), args.repeat)
        t_rest, c_rest = (t_step, c_step) if args.no_split else \
            _best(no_cg, (b.params, st, nb.idx), args.repeat)[:2]
        base = (t_step, c_step) if base is None else base
        si = info.solve
        print(f"| {v} | {size}{'' if size == '-' else f' (degree {mv.coarse_degree})'} | {int(si.iterations)}{'' if bool(si.converged) else ' (not converged)'} "
              f"| {float(si.residual):.1e} | {1e3 * t_step:.0f} | {1e3 * max(t_step - t_rest, 0):.0f} "
              f"| {1e3 * c_step:.0f} | {1e3 * max(c_step - c_rest, 0):.0f} "
              f"| {t_step / base[0]:.2f}, {c_step / base[1]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
