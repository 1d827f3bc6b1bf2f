import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest

import jax  # noqa: E402

# the tests check accuracy in float64 (importing mpsjax no longer turns it on: api.build does,
# for a float64 config; tests that build states by hand need it from the start)
jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import mpsjax  # noqa: E402,F401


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


@pytest.fixture(scope="session")
def compile_cache(tmp_path_factory):
    """JAX's persistent compilation cache for the tests that compile the same chunk again
    (a resumed or repeated run): the second compile of a program is read from disk.  Returns
    the environment for subprocesses that should share it; the settings are restored after."""
    d = tmp_path_factory.mktemp("jax_cache")
    keys = {"jax_compilation_cache_dir": str(d), "jax_persistent_cache_min_compile_time_secs": 0.0,
            "jax_persistent_cache_min_entry_size_bytes": 0}
    old = {k: getattr(jax.config, k) for k in keys}
    for k, v in keys.items():
        jax.config.update(k, v)
    yield {"JAX_COMPILATION_CACHE_DIR": str(d), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    for k, v in old.items():
        jax.config.update(k, v)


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
