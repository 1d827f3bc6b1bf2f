import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _mpsjax(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mpsjax.cli", *args], capture_output=True,
                          text=True, cwd=cwd or ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def test_run_writes_summary_and_probes(tmp_path):
    out = tmp_path / "run"
    r = _mpsjax("run", "configs/swirl2d.yaml", "--out", str(out), "--set", "particles.spacing=0.1",
                "--set", "time.t_end=0.02", "--set", "scheme=MPS-IL-GM-BK", "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    for k in ("status", "reason", "t_reached", "steps", "n_particles", "scheme", "wall_time_s",
              "compile_time_s", "cg_iterations_mean", "cg_iterations_max", "max_abs_pressure"):
        assert k in s, k
    assert s["status"] == "completed" and s["scheme"] == "MPS-IL-GM-BK"
    assert s["t_reached"] == pytest.approx(0.02) and s["n_particles"] == 121
    # the resource estimate made before allocation (mpsjax/resources.py, docs/config.md)
    assert s["resources"]["particles"] == 121 and s["resources"]["slots"] == 30
    assert s["resources"]["bytes_per_device"] > s["resources"]["coefficients"]["base"]
    rows = list(csv.DictReader((out / "probes.csv").open()))
    assert {"time", "p_centre", "n_ratio_centre"} <= set(rows[0])
    assert len(rows) == s["steps"]
    assert float(rows[-1]["time"]) == pytest.approx(0.02)
    assert (out / "config.yaml").exists()


def test_diverged_run_exits_nonzero_with_reason(tmp_path):
    out = tmp_path / "div"
    r = _mpsjax("run", "configs/swirl2d.yaml", "--out", str(out), "--set", "particles.spacing=0.1",
                "--set", "time.t_end=0.05", "--set", "divergence.pressure_factor=1e-6", "--quiet")
    assert r.returncode == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged" and "pressure" in s["reason"]
    assert s["t_reached"] < 0.05


def test_scenes_lists_all():
    r = _mpsjax("scenes")
    assert r.returncode == 0
    for name in ("hydrostatic2d", "hydrostatic3d", "swirl2d", "swirl3d", "extrude3d",
                 "elliptical_drop2d", "dambreak2d", "dambreak3d"):
        assert name in r.stdout


@pytest.mark.parametrize("argv,needle", [
    (["run", "configs/swirl2d.yaml"], "--out"),
    (["run"], "config file"),
    (["run", "--resume", "/nonexistent/run"], "--resume"),
    (["run", "configs/swirl2d.yaml", "--resume", "/tmp"], "--resume"),
    (["run", "configs/swirl2d.yaml", "--out", "x", "--bogus"], "--bogus"),
    (["frobnicate"], "frobnicate"),
])
def test_bad_command_lines_exit_2(argv, needle):
    r = _mpsjax(*argv)
    assert r.returncode == 2, r.stdout + r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_snapshot_that_cannot_be_written_is_a_one_line_error_at_the_end(tmp_path, monkeypatch,
                                                                          capsys):
    """Snapshots are written by a background thread while the loop goes on: a failed one ends
    ``mpsjax run`` with exit 1 and one line naming the file, after the other outputs; the .pvd
    lists only the files that exist."""
    from mpsjax import cli, io as mio
    real = mio.write_particles

    def write(path, state):
        if path.name == "particles_00001.vtp":
            raise OSError("No space left on device")
        real(path, state)

    monkeypatch.setattr(mio, "write_particles", write)
    out = tmp_path / "run"
    code = cli.main(["run", str(ROOT / "configs/swirl2d.yaml"), "--out", str(out), "--quiet",
                     "--set", "particles.spacing=0.1", "--set", "time.t_end=0.02",
                     "--set", "scheme=MPS-IL-GM-BK", "--set", "output.plots=false"])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert err == "mpsjax: error: particles/particles_00001.vtp: OSError: No space left on device"
    assert [f for _, f in mio.read_pvd(out / "particles.pvd")] == ["particles/particles_00000.vtp"]
    assert sorted(p.name for p in (out / "particles").iterdir()) == ["particles_00000.vtp"]
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"
