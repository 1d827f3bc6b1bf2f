import hashlib
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import jax  # noqa: E402

# the tests check accuracy in float64 (importing mpsjax no longer turns it on: api.build does,
# for a float64 config; tests that build states by hand need it from the start)
jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import mpsjax  # noqa: E402,F401
from mpsjax import neighbors, runtime  # noqa: E402

# one persistent XLA compilation cache for the whole suite, shared by the xdist workers and the
# CLI subprocesses (through the environment) and kept between sessions: tests that compile the
# same program (the same scene at the same size, whatever its t_end, Courant or alpha) compile
# it once.  MPSJAX_TEST_CACHE_DIR moves it (0: off); docs/performance.md
os.environ[runtime.ENV] = os.environ.get("MPSJAX_TEST_CACHE_DIR",
                                         str(ROOT / ".pytest_cache" / "mpsjax-xla"))
runtime.use_compilation_cache()


def lattice(n, d, l0=1.0):
    g = np.stack(np.meshgrid(*[np.arange(n) * l0] * d, indexing="ij"), -1).reshape(-1, d)
    return g - g.mean(0)


def tree_hash(root: Path) -> dict:
    """{relative path: sha256 (files) or 'dir'} of everything under ``root``."""
    if not root.exists():
        return {}
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file() else "dir" for p in sorted(root.rglob("*"))}


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def fixed_dt_steps(advance, n_steps, liquid=lambda c: c):
    """A test harness (not a driver: no detector, no redo): a jitted ``run(params, c, nbrs, dt)
    -> (c, nbrs, infos)`` of ``n_steps`` calls ``advance(params, c, nbrs, dt) -> (c, nbrs, info)``
    on a list updated first on ``liquid(c)``'s particles, ``infos`` stacked per step.  For unit
    tests of one step function (the coupled step, the inflow); runs go through mpsjax.driver."""
    def body(params, dt, carry):
        c, nb = carry
        st = liquid(c)
        nb = neighbors.update(nb, st.position, st.active, velocity=st.velocity, dt=dt)
        c, nb, info = advance(params, c, nb, dt)
        return (c, nb), info

    @jax.jit
    def run(params, c, nbrs, dt):
        (c, nbrs), infos = jax.lax.scan(lambda cr, _: body(params, dt, cr), (c, nbrs), None,
                                        length=n_steps)
        return c, nbrs, infos

    return run


@pytest.fixture(scope="session")
def compile_cache():
    """The suite's persistent compilation cache (set up above for the whole session): the
    environment that makes a subprocess share it (a resumed or repeated run reads its compiled
    chunk from disk)."""
    return {runtime.ENV: os.environ[runtime.ENV]}


SWIRL_RUN = ["particles.spacing=0.1", "time.t_end=0.06", "output.interval=0.02", "time.chunk=4",
             "checkpoint.every_steps=8", "checkpoint.keep=2", "output.plots=false"]


@pytest.fixture(scope="session")
def swirl_run(tmp_path_factory, compile_cache):
    """One short swirl2d run (121 particles, 24 steps in chunks of 4) with checkpoints, done
    once: its directory (read-only for the tests: copy it) and summary.  Tests that resume it
    or run it again compare to its probes.csv bit for bit."""
    out = tmp_path_factory.mktemp("swirl_run") / "run"
    cfg = mpsjax.load_config(Path(__file__).resolve().parents[1] / "configs/swirl2d.yaml", SWIRL_RUN)
    s = mpsjax.run(cfg, out, progress=False)
    assert s["status"] == "completed", s
    return out, s
