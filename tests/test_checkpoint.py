"""Checkpoints (mpsjax.checkpoint): a run stopped after a checkpoint (by a hook, by SIGTERM) and
resumed ends bit for bit where the uninterrupted run ends, for the MPS scenes and for the coupled
jet (liquid, neighbour list, gas and inflow states); time-based checkpoints keep the newest."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import mpsjax
from mpsjax import checkpoint as ckpt
from mpsjax import io as mio

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["particles.spacing=0.1", "time.t_end=0.06", "output.interval=0.02", "time.chunk=5"]


def test_checkpoint_resume_is_bit_for_bit(tmp_path):
    """A run stopped after a checkpoint and resumed ends in exactly the uninterrupted state."""
    cfg = mpsjax.load_config(ROOT / "configs/swirl2d.yaml", SMALL)
    full = mpsjax.run(cfg, tmp_path / "full", progress=False)
    # interrupted: every checkpointed chunk is also a possible stop; stop after the 2nd

    cfg2 = mpsjax.load_config(ROOT / "configs/swirl2d.yaml", SMALL + ["checkpoint.every_steps=1"])
    b = mpsjax.build(cfg2)
    calls = []

    def stop_after_two(rs):
        calls.append(int(rs.carry.steps))
        ckpt.save(tmp_path / "part" / "checkpoints", rs, {"snapshots": []})
        return len(calls) == 2

    (tmp_path / "part").mkdir()

    (tmp_path / "part" / "config.yaml").write_text(yaml.safe_dump(cfg2, sort_keys=False))
    res = mpsjax.simulate(b, output_times=mpsjax.api.output_times(b), after_chunk=stop_after_two)
    assert res.status == "interrupted" and 0 < float(res.state.time) < 0.06
    resumed = mpsjax.run(None, tmp_path / "part", resume=True, progress=False)
    assert resumed["status"] == full["status"] == "completed"
    assert resumed["steps"] == full["steps"]
    a = (tmp_path / "full" / "probes.csv").read_text()
    c = (tmp_path / "part" / "probes.csv").read_text()
    assert a == c                                    # every probe of every step, to the bit
    ea, ec = mio.read_pvd(tmp_path / "full" / "particles.pvd"), mio.read_pvd(tmp_path / "part" / "particles.pvd")
    assert ea[-1][0] == ec[-1][0] == pytest.approx(0.06)
    fa = mio.read_particles(tmp_path / "full" / ea[-1][1])
    fc = mio.read_particles(tmp_path / "part" / ec[-1][1])
    assert np.array_equal(fa[0], fc[0])
    for k in fa[1]:
        assert np.array_equal(fa[1][k], fc[1][k]), k


def _cli(*args):
    return subprocess.Popen([sys.executable, "-m", "mpsjax.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_sigterm_checkpoints_and_resume_matches(tmp_path):
    """SIGTERM mid-run: exit 143, a checkpoint, only complete files; --resume then gives the
    uninterrupted run's final state bit for bit."""
    sets = ["particles.spacing=0.1", "time.t_end=0.2", "output.interval=0.004", "time.chunk=2"]
    args = [a for s in sets for a in ("--set", s)]
    ref = _cli("run", "configs/swirl2d.yaml", "--out", str(tmp_path / "ref"), "--quiet", *args)
    p = _cli("run", "configs/swirl2d.yaml", "--out", str(tmp_path / "cut"), "--quiet", *args)
    pvd = tmp_path / "cut" / "particles.pvd"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        if pvd.exists() and len(mio.read_pvd(pvd)) >= 4:
            break
        time.sleep(0.01)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 143, out + err
    cut = tmp_path / "cut"
    s = json.loads((cut / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0 < s["t_reached"] < 0.2
    assert not [f for f in cut.rglob("*") if ".tmp" in f.name]
    for t, f in mio.read_pvd(pvd):                   # every listed snapshot is complete
        pts, fields = mio.read_particles(cut / f)
        assert len(pts) == s["n_particles"] and len(fields["pressure"]) == len(pts)
    r = _cli("run", "--resume", str(cut), "--quiet")
    out, err = r.communicate(timeout=300)
    assert r.returncode == 0, out + err
    ref.communicate(timeout=300)
    assert ref.returncode == 0
    assert (cut / "probes.csv").read_text() == (tmp_path / "ref" / "probes.csv").read_text()
    ea, eb = mio.read_pvd(pvd), mio.read_pvd(tmp_path / "ref" / "particles.pvd")
    assert ea == eb
    fa, fb = mio.read_particles(cut / ea[-1][1]), mio.read_particles(tmp_path / "ref" / eb[-1][1])
    assert np.array_equal(fa[0], fb[0]) and all(np.array_equal(fa[1][k], fb[1][k]) for k in fa[1])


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


def test_jet2d_checkpoint_resume_is_bit_for_bit(tmp_path):
    """The coupled driver checkpoints (liquid, neighbour list, gas and inflow states): a jet2d
    run stopped after its 2nd chunk and resumed with ``mpsjax run --resume`` gives the
    uninterrupted run's probes.csv and gas field exactly."""


    sets = ["time.t_end=1e-5", "time.chunk=5", "output.plots=false", "output.vtk=false",
            "geometry.box_length=1e-3", "geometry.box_height=1e-3"]
    cfg = mpsjax.load_config("configs/jet2d.yaml", overrides=sets)
    full = mpsjax.run(cfg, tmp_path / "full", progress=False)
    assert full["status"] == "completed", full["reason"]
    part = tmp_path / "part"
    part.mkdir()
    (part / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    calls = []

    def stop_after_two(rs):
        calls.append(int(rs.carry.steps))
        ckpt.save(part / "checkpoints", rs, {"snapshots": []})
        return len(calls) == 2

    res = mpsjax.simulate(mpsjax.build(cfg), after_chunk=stop_after_two)
    assert res.status == "interrupted" and calls == [5, 10]
    resumed = mpsjax.run(None, part, resume=True, progress=False)
    assert resumed["status"] == "completed" and resumed["steps"] == full["steps"] == 20
    assert (part / "probes.csv").read_text() == (tmp_path / "full" / "probes.csv").read_text()
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader
    from vtkmodules.util.numpy_support import vtk_to_numpy
    fields = []
    for d in (tmp_path / "full", part):
        r = vtkXMLImageDataReader()
        r.SetFileName(str(d / "gas.vti"))
        r.Update()
        cd = r.GetOutput().GetCellData()
        fields.append([vtk_to_numpy(cd.GetArray(i)) for i in range(cd.GetNumberOfArrays())])
    assert len(fields[0]) >= 2
    for a, c in zip(*fields):
        assert np.array_equal(a, c)
