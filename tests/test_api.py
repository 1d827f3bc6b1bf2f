"""The Python API (mpsjax.api): build, simulate, the probe plot's reference."""
from pathlib import Path

import numpy as np
import pytest

import mpsjax

ROOT = Path(__file__).resolve().parents[1]


def test_build_unpacks_to_state_and_step():
    cfg = mpsjax.load_config(ROOT / "configs/swirl2d.yaml", ["particles.spacing=0.1"])
    state, step = mpsjax.build(cfg)
    assert state.position.shape == (121, 2) and callable(step)


def test_probe_plot_finds_the_scene_reference():
    b = mpsjax.build(mpsjax.load_config(ROOT / "configs/swirl2d.yaml", ["particles.spacing=0.1"]))
    ref, name = mpsjax.api.reference_probes(b)
    assert name.startswith("swirl2d_") and set(ref) == {"p_centre"}
    t, p = ref["p_centre"]
    assert np.all(np.diff(t) > 0) and p[0] == pytest.approx(b.scene.exact["p_centre_initial"], rel=0.1)
    b = mpsjax.build(mpsjax.load_config(ROOT / "configs/elliptical_drop2d.yaml", ["particles.spacing=0.1"]))
    assert mpsjax.api.reference_probes(b) == ({}, None)
