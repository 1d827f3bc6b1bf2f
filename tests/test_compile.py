"""Compilations per run (issue 15): parameters that do not change a shape are traced values, so
a second ``mpsjax.simulate`` with other alpha, beta, c_s, viscosity, t_end, Courant number and
CG tolerance compiles nothing new.  Counted with jax's monitoring events: every XLA compile
request goes through the persistent cache (tests/conftest.py turns it on); a request that is
not a cache hit is a new compilation.  Tiny swirl (l0 = 0.1 m, 121 particles)."""
import os
from pathlib import Path

import jax
import numpy as np
import pytest
from jax import monitoring

import mpsjax
from mpsjax import runtime

ROOT = Path(__file__).resolve().parents[1]
TINY = ["particles.spacing=0.1", "time.t_end=0.02", "time.chunk=10"]
OTHER = ["anticlustering.alpha=2.0", "anticlustering.beta=1.5", "anticlustering.sound_speed=7.0",
         "fluid.viscosity=1e-4", "time.t_end=0.03", "time.courant=0.15",
         "pressure.tolerance=1e-7"]
REQUEST = "/jax/compilation_cache/compile_requests_use_cache"
HIT = "/jax/compilation_cache/cache_hits"


@pytest.fixture(scope="module")
def counts(tmp_path_factory):
    """Running totals {event: count} of the cache's compile requests and hits; with the suite's
    cache turned off (MPSJAX_TEST_CACHE_DIR=0) a cache of this module's own is used."""
    c = {REQUEST: 0, HIT: 0}

    def listen(event, **kw):
        if event in c:
            c[event] += 1
    monitoring.register_event_listener(listen)
    with pytest.MonkeyPatch.context() as mp:
        if runtime.cache_dir() is None:
            mp.setenv(runtime.ENV, str(tmp_path_factory.mktemp("xla")))
            runtime.use_compilation_cache()
        yield c
    runtime.use_compilation_cache()


def new_compilations(counts, f):
    """(f(), XLA compilations f caused: compile requests that the cache did not serve)."""
    before = dict(counts)
    out = f()
    return out, (counts[REQUEST] - before[REQUEST]) - (counts[HIT] - before[HIT]), \
        counts[REQUEST] - before[REQUEST]


def test_the_counter_sees_a_new_program(counts):
    """A program with a constant never compiled before is one new compilation; the same program
    again in a new jit is none (served by the cache)."""
    assert jax.config.jax_compilation_cache_dir, "the test suite runs with the cache on"
    c = 1.0 + int.from_bytes(os.urandom(6), "little") / 2**48    # never seen by the cache
    x = np.ones(3)
    _, new, _ = new_compilations(counts, lambda: jax.jit(lambda x: x * c + 1.0)(x))
    assert new == 1
    _, new, requests = new_compilations(counts, lambda: jax.jit(lambda x: x * c + 1.0)(x))
    assert (new, requests) == (0, 1)


def test_shape_free_parameters_compile_nothing_new(counts):
    cfg = mpsjax.load_config(ROOT / "configs/swirl2d.yaml", TINY)
    first = mpsjax.simulate(cfg)
    other = mpsjax.load_config(ROOT / "configs/swirl2d.yaml", TINY + OTHER)
    second, new, requests = new_compilations(counts, lambda: mpsjax.simulate(other))
    assert first.status == second.status == "completed"
    # the new values took effect: a later t_end and smaller Courant steps
    assert float(second.state.time) == pytest.approx(0.03)
    assert second.steps > first.steps * 1.5
    assert requests >= 1 and new == 0, (requests, new)


def test_the_cache_directory_follows_setting_then_environment_then_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(runtime.ENV, raising=False)
    assert runtime.cache_dir() == tmp_path / "xdg" / "mpsjax" / "xla"
    for off in ("", "0", "false", "OFF"):
        monkeypatch.setenv(runtime.ENV, off)
        assert runtime.cache_dir() is None
    monkeypatch.setenv(runtime.ENV, str(tmp_path / "env"))
    assert runtime.cache_dir() == tmp_path / "env"
    assert runtime.cache_dir(str(tmp_path / "set")) == tmp_path / "set"
    assert runtime.cache_dir(False) is None
    with pytest.raises(mpsjax.ConfigError, match="runtime.compilation_cache: must be a directory"):
        mpsjax.load_config(ROOT / "configs/swirl2d.yaml", ["runtime.compilation_cache=3"])
    cfg = mpsjax.load_config(ROOT / "configs/swirl2d.yaml", ["runtime.compilation_cache=false"])
    assert cfg["runtime"]["compilation_cache"] is False
