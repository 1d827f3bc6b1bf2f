"""scripts/bench_gpu.py (issue 15, part 4) runs on CPU: one tiny case of its measurement."""
import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_gpu", ROOT / "scripts" / "bench_gpu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_gpu_measures_a_tiny_case(bench, monkeypatch):
    """The spacing scaling and the neighbours / step / solve split (the driver's loop, whose
    run the rest of the suite tests, is left out: ``loop=False``)."""
    monkeypatch.chdir(ROOT)
    l0 = bench.spacing_for("swirl2d", 200)
    s = bench.measure("swirl2d", l0, "float32", 2, loop=False)
    assert 150 <= s["particles"] <= 270           # the spacing was scaled to ~200 particles
    assert s["ms_solve"] <= s["ms_step"]           # the solve is a part of the step
    for key in ("ms_neighbours", "ms_step", "bytes_per_particle"):
        assert math.isfinite(s[key]) and s[key] > 0, key
    assert s["particle_steps_per_s"] is None
