"""Checkpoints (mpsjax.checkpoint): a run stopped after a checkpoint (by a hook, by SIGTERM) and
resumed ends bit for bit where the uninterrupted run ends, for the MPS scenes and for the coupled
jet (liquid, neighbour list, gas and inflow states); time-based checkpoints keep the newest."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import mpsjax
from mpsjax import checkpoint as ckpt
from mpsjax import io as mio
from mpsjax.cli import main

from conftest import tree_hash

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["particles.spacing=0.1", "time.t_end=0.06", "output.interval=0.02", "time.chunk=5"]


def _damage(step_dir: Path):
    """Truncate every array data file of one checkpoint (a disk that filled up mid-write)."""
    for f in (step_dir / "arrays").rglob("*"):
        if f.is_file() and f.parent.name == "d":
            f.write_bytes(f.read_bytes()[:10])


def _steps(d: Path):
    return sorted(int(p.name) for p in (d / "checkpoints").iterdir() if p.name.isdigit())


def test_resume_falls_back_from_a_damaged_checkpoint_bit_for_bit(swirl_run, tmp_path, capfd):
    """The newest checkpoint truncated: ``--resume`` warns in one line, continues from the
    previous one and ends in exactly the uninterrupted run's probes and particles."""
    src, full = swirl_run
    d = tmp_path / "run"
    shutil.copytree(src, d)
    older, newest = _steps(d)
    _damage(d / "checkpoints" / str(newest))
    rc = main(["run", "--resume", str(d), "--quiet"])
    out, err = capfd.readouterr()
    assert rc == 0 and "Traceback" not in out + err, out + err
    assert err.strip().splitlines() == [err.strip()] and err.startswith(
        f"mpsjax: warning: checkpoint {newest} in {d / 'checkpoints'} is unreadable"), err
    assert f"falling back to checkpoint {older}" in err
    s = json.loads((d / "summary.json").read_text())
    assert s["status"] == "completed" and s["steps"] == full["steps"]
    assert (d / "probes.csv").read_text() == (src / "probes.csv").read_text()   # to the bit
    ea, ec = mio.read_pvd(src / "particles.pvd"), mio.read_pvd(d / "particles.pvd")
    assert ea == ec and ea[-1][0] == pytest.approx(0.06)
    fa, fc = mio.read_particles(src / ea[-1][1]), mio.read_particles(d / ec[-1][1])
    assert np.array_equal(fa[0], fc[0]) and all(np.array_equal(fa[1][k], fc[1][k]) for k in fa[1])


def _config(d, edit):
    p = d / "config.yaml"
    p.write_text(edit(p.read_text()))


def _scene(name):
    return lambda d: shutil.copy(ROOT / f"configs/{name}.yaml", d / "config.yaml")


def _old_format(d):
    for m in (d / "checkpoints").glob("*/meta/metadata"):
        meta = json.loads(m.read_text())
        del meta["fingerprint"]
        m.write_text(json.dumps(meta))


def _all_damaged(d):
    for s in _steps(d):
        _damage(d / "checkpoints" / str(s))


# (id, mutate(run dir), words of the one-line error, warning lines before it)
RESUME_CASES = [
    ("another scene's config.yaml", _scene("hydrostatic2d"),
     ["the checkpoint in", "was written with other settings than config.yaml",
      "scene ('swirl2d' -> 'hydrostatic2d')"], 0),
    ("the elliptical drop's config.yaml (hung at 99 % CPU)", _scene("elliptical_drop2d"),
     ["scene ('swirl2d' -> 'elliptical_drop2d')"], 0),
    ("a changed setting", lambda d: _config(d, lambda t: t.replace("spacing: 0.1", "spacing: 0.05")),
     ["other settings than config.yaml: particles.spacing (0.1 -> 0.05)"], 0),
    ("t_end below the checkpoint's time", lambda d: _config(d, lambda t: t.replace("t_end: 0.06", "t_end: 0.01")),
     ["time.t_end: 0.01 s is not beyond the time of the checkpoint"], 0),
    ("a checkpoint without fingerprint", _old_format, ["has format 1, this mpsjax reads format 2"], 0),
    ("every checkpoint damaged", _all_damaged, ["--resume: no readable checkpoint in"], 2),
    ("no marker: not a run directory", lambda d: (d / ".mpsjax-run.json").unlink(),
     ["is not an mpsjax run directory"], 0),
    ("no checkpoint", lambda d: shutil.rmtree(d / "checkpoints"), ["--resume: no checkpoint in"], 0),
]


@pytest.mark.parametrize("name, mutate, words, warnings", RESUME_CASES,
                         ids=[c[0] for c in RESUME_CASES])
def test_unsafe_resume_is_refused(name, mutate, words, warnings, swirl_run, tmp_path, capfd):
    """Issue 17 kind 5: exit 2, one error line naming what differs (after ``warnings`` one-line
    warnings), no traceback, nothing in the run directory changed, nothing built."""
    d = tmp_path / "run"
    shutil.copytree(swirl_run[0], d)
    mutate(d)
    before = tree_hash(d)
    rc = main(["run", "--resume", str(d), "--quiet"])
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and "Traceback" not in out + err and len(lines) == warnings + 1, out + err
    assert all(line.startswith("mpsjax: warning: checkpoint") for line in lines[:-1]), err
    assert lines[-1].startswith("mpsjax: error: ") and all(w in lines[-1] for w in words), lines[-1]
    assert tree_hash(d) == before


def _cli(*args, env=None):
    return subprocess.Popen([sys.executable, "-m", "mpsjax.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})


def _wait_for(cond, timeout=900):
    """Poll ``cond`` (a loaded machine compiles slowly: the limit only stops a hung test)."""
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.01)


def test_sigterm_checkpoints_and_resume_matches(tmp_path, compile_cache):
    """SIGTERM mid-run: exit 143, a checkpoint, only complete files; --resume then gives the
    uninterrupted run's final state bit for bit (the resume and the reference, run in this
    process, read the compiled chunk from the compilation cache)."""
    sets = ["particles.spacing=0.1", "time.t_end=0.2", "output.interval=0.004", "time.chunk=2",
            "output.plots=false"]
    args = [a for s in sets for a in ("--set", s)]
    cut = tmp_path / "cut"
    p = _cli("run", "configs/swirl2d.yaml", "--out", str(cut), "--quiet", *args, env=compile_cache)
    pvd = cut / "particles.pvd"
    _wait_for(lambda: pvd.exists() and len(mio.read_pvd(pvd)) >= 4)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 143, out + err
    s = json.loads((cut / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0 < s["t_reached"] < 0.2
    assert not [f for f in cut.rglob("*") if ".tmp" in f.name]
    for t, f in mio.read_pvd(pvd):                   # every listed snapshot is complete
        pts, fields = mio.read_particles(cut / f)
        assert len(pts) == s["n_particles"] and len(fields["pressure"]) == len(pts)
    assert main(["run", "--resume", str(cut), "--quiet"]) == 0
    ref = mpsjax.run(mpsjax.load_config(ROOT / "configs/swirl2d.yaml", sets), tmp_path / "ref",
                     progress=False)
    assert ref["status"] == "completed"
    assert (cut / "probes.csv").read_text() == (tmp_path / "ref" / "probes.csv").read_text()
    ea, eb = mio.read_pvd(pvd), mio.read_pvd(tmp_path / "ref" / "particles.pvd")
    assert ea == eb
    fa, fb = mio.read_particles(cut / ea[-1][1]), mio.read_particles(tmp_path / "ref" / eb[-1][1])
    assert np.array_equal(fa[0], fb[0]) and all(np.array_equal(fa[1][k], fb[1][k]) for k in fa[1])


def test_sigterm_during_compilation_exits_at_once_with_a_checkpoint(tmp_path):
    """SIGTERM while the first chunk compiles (it used to wait for the compile, and a mismatched
    resume ignored it): exit 143 with the interrupted line and a step-0 checkpoint of the same
    settings, no traceback."""
    out = tmp_path / "run"
    p = _cli("run", "configs/swirl2d.yaml", "--out", str(out), "--quiet",
             "--set", "particles.spacing=0.1", "--set", "time.chunk=7")
    _wait_for(lambda: (out / "particles" / "particles_00000.vtp").exists())  # then: the compile
    p.send_signal(signal.SIGTERM)
    stdout, err = p.communicate(timeout=300)
    assert p.returncode == 143 and "Traceback" not in stdout + err, stdout + err
    assert stdout.startswith("interrupted: t = 0 s, 0 steps") and "during compilation" in stdout
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    cfg = mpsjax.load_config(out / "config.yaml")
    raw = ckpt.read(out / "checkpoints", settings=mpsjax.api.resume_settings(cfg))
    assert int(raw["arrays"]["counters"]["steps"]) == 0


def test_time_based_checkpoints_keep_the_newest(tmp_path):
    cfg = mpsjax.load_config(ROOT / "configs/swirl2d.yaml",
                             SMALL + ["checkpoint.every_minutes=1e-9", "checkpoint.keep=2",
                                      "precision=float32"])
    s = mpsjax.run(cfg, tmp_path, progress=False)

    steps = sorted(int(p.name) for p in (tmp_path / "checkpoints").iterdir() if p.name.isdigit())
    assert len(steps) == 2 and steps[-1] == ckpt.latest_step(tmp_path / "checkpoints") < s["steps"]
    run, extra = ckpt.restore(tmp_path / "checkpoints")
    assert run.carry.state.position.dtype == np.float32 and int(run.carry.steps) == steps[-1]
    assert len(extra["snapshots"]) >= 1
    pts, fields = mio.read_particles(tmp_path / mio.read_pvd(tmp_path / "particles.pvd")[-1][1])
    assert fields["pressure"].dtype == np.float32 and np.all(np.isfinite(fields["pressure"]))


def test_jet2d_checkpoint_resume_is_bit_for_bit(tmp_path, compile_cache):
    """The coupled driver checkpoints (liquid, neighbour list, gas and inflow states): a jet2d
    run resumed with ``mpsjax run --resume`` from its own newest checkpoint (after 15 of 20
    steps) gives the uninterrupted run's probes.csv and gas field exactly."""
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader
    from vtkmodules.util.numpy_support import vtk_to_numpy

    sets = ["time.t_end=1e-5", "time.chunk=5", "output.plots=false", "output.vtk=false",
            "geometry.box_length=1e-3", "geometry.box_height=1e-3", "checkpoint.every_steps=5"]
    cfg = mpsjax.load_config("configs/jet2d.yaml", overrides=sets)
    d = tmp_path / "run"
    full = mpsjax.run(cfg, d, progress=False)
    assert full["status"] == "completed" and full["steps"] == 20, full["reason"]
    assert _steps(d) == [10, 15]
    shutil.copytree(d, tmp_path / "full")
    resumed = mpsjax.run(None, d, resume=True, progress=False)
    assert resumed["status"] == "completed" and resumed["steps"] == 20
    assert (d / "probes.csv").read_text() == (tmp_path / "full" / "probes.csv").read_text()
    fields = []
    for r_dir in (tmp_path / "full", d):
        r = vtkXMLImageDataReader()
        r.SetFileName(str(r_dir / "gas.vti"))
        r.Update()
        cd = r.GetOutput().GetCellData()
        fields.append([vtk_to_numpy(cd.GetArray(i)) for i in range(cd.GetNumberOfArrays())])
    assert len(fields[0]) >= 2
    for a, c in zip(*fields):
        assert np.array_equal(a, c)
