"""Config validation (mpsjax.config): every bad setting is a one-line error naming the key (via
``mpsjax check``: exit status 2, no traceback); defaults that follow other settings.

``mpsjax check`` runs in-process (``cli.main``: no interpreter and jax import per case);
tests/test_cli.py runs the real command line in a subprocess."""
import contextlib
import io
import os
import subprocess
from pathlib import Path

import pytest

import mpsjax
from mpsjax import cli

ROOT = Path(__file__).resolve().parents[1]


def _mpsjax(*args, cwd=None):
    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(cwd or ROOT)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = cli.main(list(args))
            except SystemExit as e:
                rc = e.code
    finally:
        os.chdir(old)
    return subprocess.CompletedProcess(args, rc, out.getvalue(), err.getvalue())


@pytest.mark.parametrize("args,key", [
    (["--set", "particles.spacing=-0.01"], "particles.spacing"),
    (["--set", "time.courant=1.5"], "time.courant"),
    (["--set", "scheme=MPS-HL-IL"], "scheme"),
    (["--set", "scheme=MPS-QQ"], "scheme"),
    (["--set", "precision=float16"], "precision"),
    (["--set", "anticlustering.alpah=1"], "anticlustering.alpah"),
    (["--set", "pressure.tolerance=abc"], "pressure.tolerance"),
    (["--set", "precision=float32", "--set", "pressure.tolerance=1e-8"], "pressure.tolerance"),
    (["--set", "time.t_end=0"], "time.t_end"),
    (["--set", "effects=[walls]"], "effects"),
    (["--set", "gravity=[0, 0, -9.8]"], "gravity"),
    (["--set", "geometry.lenght=2"], "geometry.lenght"),
    (["--set", "nosuchkey=1"], "nosuchkey"),
    (["--set", "time.chunk=2.5"], "time.chunk"),
    (["--set", "output.interval=-0.1"], "output.interval"),
    (["--set", "output.vtk=maybe"], "output.vtk"),
    (["--set", "checkpoint.every_steps=1.5"], "checkpoint.every_steps"),
    (["--set", "time.dt_min=1"], "time.dt_min"),
    (["--set", "neighbors.backend=octree"], "neighbors.backend"),
    (["--set", "particles"], "--set particles"),
    (["--set", "fluid=1"], "fluid"),
    (["--set", "anticlustering.approach_width=-0.1"], "anticlustering.approach_width"),
    (["--set", "calibration.damping=0"], "calibration.damping"),
])
def test_bad_settings_exit_2_naming_the_key(tmp_path, args, key):
    r = _mpsjax("check", "configs/swirl2d.yaml", *args)
    assert r.returncode == 2, r.stdout + r.stderr
    assert key in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_unknown_key_suggests(tmp_path):
    r = _mpsjax("check", "configs/swirl2d.yaml", "--set", "anticlustering.alpah=1")
    assert "did you mean 'alpha'" in r.stderr


def test_missing_file_and_unknown_scene(tmp_path):
    r = _mpsjax("check", str(tmp_path / "nope.yaml"))
    assert r.returncode == 2 and "not found" in r.stderr
    (tmp_path / "c.yaml").write_text("scene: swril2d\n")
    r = _mpsjax("check", str(tmp_path / "c.yaml"))
    assert r.returncode == 2 and "did you mean 'swirl2d'" in r.stderr


def test_bad_yaml_and_scene_geometry(tmp_path):
    (tmp_path / "a.yaml").write_text("scene: swirl2d\nparticles: [1, 2\n")
    r = _mpsjax("check", str(tmp_path / "a.yaml"))
    assert r.returncode == 2 and "not valid YAML" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "b.yaml").write_text("scene: swirl2d\nparticles: 3\n")
    r = _mpsjax("check", str(tmp_path / "b.yaml"))
    assert r.returncode == 2 and "particles" in r.stderr and "Traceback" not in r.stderr


def test_pressure_tolerance_default_follows_the_precision():
    """float32 CG cannot reach float64's 1e-8 (pressure._pcg judges the true residual), so the
    default is 1e-5 there; an explicit tolerance is kept."""

    tol = lambda *ov: mpsjax.load_config("configs/swirl3d.yaml", list(ov))["pressure"]["tolerance"]
    assert tol() == 1e-8 and tol("precision=float32") == 1e-5
    assert tol("precision=float32", "pressure.tolerance=1e-4") == 1e-4
    assert tol("pressure.tolerance=1e-10") == 1e-10
