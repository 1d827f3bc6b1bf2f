"""Cost of a gradient through a rollout against the forward rollout (docs/gradients.md).

For N steps of the 2D swirl on a fixed dt schedule (mpsjax.rollout): wall time (best of 5,
interleaved) of the jitted forward loss and of the jitted value_and_grad (w.r.t. alpha, beta,
c_s, density), and XLA's
peak temporary memory of each compiled program (``memory_analysis().temp_size_in_bytes``),
with remat chunks of sqrt(N) steps and, for comparison, one chunk of N steps (the reverse pass
then keeps every step's residuals).

    .venv/bin/python scripts/bench_gradient.py [--spacing 0.05] [--steps 100 1000] [--json out]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp

import mpsjax
from mpsjax import driver, neighbors
from mpsjax import rollout as ro


def setup(spacing, steps, dt):
    cfg = mpsjax.load_config(None, [f"particles.spacing={spacing}", "time.t_end=10",
                                    "anticlustering.sound_speed=1.0"],
                             data={"scene": "swirl2d", "scheme": "MPS-HS-HL-ECS-GC-OK-AC"})
    b = mpsjax.build(cfg)
    m = b.model
    nb = neighbors.allocate(b.state.position, b.state.active, m.r_search, 0.5 * m.spacing, 1.5)
    dts = jnp.full(steps, dt, b.state.position.dtype)
    return b, nb, dts


def measure(b, nb, dts, chunk, repeat=5):
    roll = ro.make_rollout(b.model, b.probes, chunk)
    scale = 1e4

    def loss(theta):
        params = dict(b.params, alpha=theta[0], beta=theta[1], sound_speed=theta[2],
                      density=theta[3])
        fin, rows = roll(params, ro.init_carry(b.state, nb), dts)
        return jnp.mean((rows["p_centre"] / scale) ** 2), fin

    theta = jnp.asarray([3.0, 2.0, 1.0, 1000.0])
    # a list that holds for the whole rollout (grown outside jit if it overflowed)
    fwd = jax.jit(lambda nbrs: roll(dict(b.params), ro.init_carry(b.state, nbrs), dts))
    _, _, nb = ro.run_checked(lambda nbrs: (None, fwd(nbrs)[0]), nb, b.state.position,
                              b.state.active, b.model.r_search, 1.5)
    out, comps = {}, {}
    for name, f in (("forward", loss), ("gradient", jax.value_and_grad(loss, has_aux=True))):
        tc = time.perf_counter()
        comp = comps[name] = jax.jit(f).lower(theta).compile()
        compile_s = time.perf_counter() - tc
        mem = comp.memory_analysis()
        res = comp(theta)
        jax.block_until_ready(res)
        fin = res[1] if name == "forward" else res[0][1]
        if int(fin.code) in (driver.REDO_OVERFLOW, driver.REDO_SKIN):
            raise RuntimeError(f"{name}: the neighbour list overflowed at theta")
        ro.check(fin)
        out[name] = dict(compile_s=compile_s, wall_s=float("inf"),
                         temp_bytes=int(mem.temp_size_in_bytes) if mem is not None else None)
    # interleaved, best of ``repeat``: on a shared machine the minimum is the least disturbed
    for _ in range(repeat):
        for name, comp in comps.items():
            t = time.perf_counter()
            jax.block_until_ready(comp(theta))
            out[name]["wall_s"] = min(out[name]["wall_s"], time.perf_counter() - t)
    out["ratio"] = out["gradient"]["wall_s"] / out["forward"]["wall_s"]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--spacing", type=float, default=0.05)
    ap.add_argument("--steps", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--no-plain", action="store_true", help="skip the one-chunk comparison")
    ap.add_argument("--json")
    a = ap.parse_args()
    results = []
    for n in a.steps:
        b, nb, dts = setup(a.spacing, n, a.dt)
        for label, chunk in (("remat sqrt(N)", ro.default_chunk(n)), ("one chunk of N", n)):
            if a.no_plain and chunk == n:
                continue
            r = measure(b, nb, dts, chunk)
            r.update(steps=n, chunk=chunk, label=label, particles=int(b.state.n))
            results.append(r)
            print(f"N = {n:5d}  {label:15s} chunk {chunk:5d}: forward {r['forward']['wall_s']:.3f} s"
                  f", gradient {r['gradient']['wall_s']:.3f} s, ratio {r['ratio']:.2f}; temp "
                  f"memory forward {r['forward']['temp_bytes'] / 2**20:.1f} MiB, gradient "
                  f"{r['gradient']['temp_bytes'] / 2**20:.1f} MiB", flush=True)
    meta = dict(device=str(jax.devices()[0]), cpu_count=os.cpu_count(),
                machine=platform.machine(), jax=jax.__version__, spacing=a.spacing, dt=a.dt)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(meta=meta, results=results), f, indent=2)
    print(json.dumps(meta))


if __name__ == "__main__":
    main()
