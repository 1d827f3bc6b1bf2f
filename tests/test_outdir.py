"""Output directories (mpsjax.outdir, issue 17 kind 1): ``run``, ``sweep`` and ``calibrate``
write only into a new or empty directory or an earlier output of the same kind and config, never
touch a file they did not write, never overwrite the input config, and refuse everything else
with exit 2 and a one-line message naming the path -- before anything is built or compiled."""
import os
import shutil
from pathlib import Path

import pytest
import yaml

import mpsjax
from mpsjax import outdir
from mpsjax.cli import main

from conftest import tree_hash

ROOT = Path(__file__).resolve().parents[1]
SWIRL = str(ROOT / "configs/swirl2d.yaml")
SETS = ["particles.spacing=0.1", "time.t_end=0.06"]
ARGS = [a for s in SETS for a in ("--set", s)]


def run_dir(d: Path, settings=None, kind="run", files=("config.yaml", "summary.json")) -> Path:
    """An earlier output directory of ``settings`` (default: swirl2d with SETS) holding our
    ``files`` (recorded in the marker)."""
    cfg = mpsjax.load_config(SWIRL, SETS) if settings is None else settings
    od = outdir.claim(d, kind, cfg)
    for f in files:
        (d / f).write_text(yaml.safe_dump(cfg) if f == "config.yaml" else "{}")
    od.record(*files)
    return d


def user_config(d: Path) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    p = d / "config.yaml"
    p.write_text("# my notes on this run\n" + (ROOT / "configs/swirl2d.yaml").read_text())
    return p


def _file(t: Path) -> Path:
    t.write_text("not a directory")
    return t


def _user_particles(t: Path) -> Path:
    (t / "d/particles").mkdir(parents=True)
    (t / "d/particles/notes.txt").write_text("mine")
    return t / "d"


def _vtp_of_user(t: Path) -> Path:
    d = run_dir(t / "out")
    (d / "particles").mkdir()
    (d / "particles/particles_00001.vtp").write_text("mine")
    return d


def _edited_summary(t: Path) -> Path:
    d = run_dir(t / "out")
    (d / "summary.json").write_text('{"my": "edit"}')
    return d


def _read_only(t: Path) -> Path:
    d = t / "ro"
    d.mkdir()
    d.chmod(0o500)
    return d


# (id, setup(tmp_path) -> argv, words the one-line message must contain)
CASES = [
    ("input config in its own --out dir",
     lambda t: ["run", str(user_config(t / "d")), "--out", str(t / "d"), *ARGS],
     ["is not empty and is not an mpsjax output directory", "config.yaml"]),
    ("input config.yaml of an earlier run, --out that run",
     lambda t: ["run", str(run_dir(t / "d") / "config.yaml"), "--out", str(t / "d"), *ARGS],
     ["config.yaml is the input config, which is never overwritten"]),
    ("user's file under particles/, no marker",
     lambda t: ["run", SWIRL, "--out", str(_user_particles(t)), *ARGS],
     ["is not empty and is not an mpsjax output directory", "'particles'"]),
    ("user's file at a snapshot name of an earlier run",
     lambda t: ["run", SWIRL, "--out", str(_vtp_of_user(t)), *ARGS],
     ["particles/particles_00001.vtp is not a file mpsjax wrote"]),
    ("a file of the earlier run edited since",
     lambda t: ["run", SWIRL, "--out", str(_edited_summary(t)), *ARGS],
     ["summary.json is not a file mpsjax wrote"]),
    ("an earlier run of another config",
     lambda t: ["run", SWIRL, "--out", str(run_dir(t / "d")), *ARGS, "--set", "time.t_end=0.05"],
     ["holds the output of a different run config", "time.t_end (0.06 -> 0.05)"]),
    ("the output of another command",
     lambda t: ["run", SWIRL, "--out", str(run_dir(t / "d", kind="sweep")), *ARGS],
     ["holds the output of mpsjax sweep, not of run"]),
    ("--out an existing file",
     lambda t: ["run", SWIRL, "--out", str(_file(t / "f.txt")), *ARGS],
     ["f.txt: is an existing file, not a directory"]),
    ("--out below a file (cannot be created)",
     lambda t: ["run", SWIRL, "--out", str(_file(t / "f.txt") / "sub"), *ARGS],
     ["f.txt/sub: cannot create the directory (Not a directory)"]),
    ("--out /proc", lambda t: ["run", SWIRL, "--out", "/proc", *ARGS],
     ["--out /proc: is under the system directory /proc"]),
    ("--out under /proc", lambda t: ["run", SWIRL, "--out", "/proc/self/mpsjax", *ARGS],
     ["/proc/self/mpsjax: is under the system directory /proc"]),
    ("sweep --out an existing file",
     lambda t: ["sweep", str(ROOT / "configs/sweep_swirl2d.yaml"), "--out", str(_file(t / "f.txt")),
                "--quiet"],
     ["--out", "f.txt: is an existing file"]),
    ("sweep: input config in its own --out dir",
     lambda t: ["sweep", str(user_config(t / "d")), "--out", str(t / "d"), "--quiet",
                "--param", "anticlustering.alpha=1,2", *ARGS],
     ["is not empty and is not an mpsjax output directory"]),
    ("calibrate --out /proc",
     lambda t: ["calibrate", str(ROOT / "configs/calibrate_swirl2d.yaml"), "--out", "/proc/x",
                "--quiet"],
     ["/proc/x: is under the system directory /proc"]),
    pytest.param("--out a read-only directory", lambda t: ["run", SWIRL, "--out", str(_read_only(t)), *ARGS],
                 ["ro: cannot write there (Permission denied)"],
                 marks=pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")),
]


@pytest.mark.parametrize("name, setup, words", CASES, ids=[getattr(c, "values", c)[0] for c in CASES])
def test_unsafe_out_is_refused_before_anything_runs(name, setup, words, tmp_path, capfd):
    argv = setup(tmp_path)
    before = tree_hash(tmp_path)
    rc = main(argv)
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in out + err, out + err
    assert lines[0].startswith("mpsjax: error: ") and all(w in lines[0] for w in words), lines[0]
    assert tree_hash(tmp_path) == before                 # not one file of the user's changed
    if (tmp_path / "ro").exists():
        (tmp_path / "ro").chmod(0o700)


def test_rerun_keeps_the_users_files_and_replaces_its_own(swirl_run, tmp_path):
    """The same config run again into its directory: the user's files (under particles/ too)
    are untouched, the run's own files are written anew (the same probes, bit for bit)."""
    src, _ = swirl_run
    d = tmp_path / "run"
    shutil.copytree(src, d)
    (d / "particles/notes.txt").write_text("my notes")
    (d / "analysis.py").write_text("print('mine')")
    mine = {k: v for k, v in tree_hash(d).items() if k in ("particles/notes.txt", "analysis.py")}
    cfg = mpsjax.load_config(d / "config.yaml")
    s = mpsjax.run(cfg, d, progress=False)
    assert s["status"] == "completed"
    assert {k: tree_hash(d)[k] for k in mine} == mine
    assert (d / "probes.csv").read_text() == (src / "probes.csv").read_text()
    od = outdir.claim(d, "run", cfg, writes=mpsjax.api.RUN_FILES)
    assert "particles/notes.txt" not in od.files and od.own("particles/particles_00003.vtp")
    assert sorted(os.listdir(d / "checkpoints")) == sorted(os.listdir(src / "checkpoints"))


def test_clear_deletes_only_own_unchanged_files(tmp_path):
    """``OutDir.clear`` (a fresh run over an earlier one): own files go, a file edited since
    and the user's files stay."""
    d = run_dir(tmp_path / "d", files=("config.yaml", "summary.json", "probes.csv"))
    (d / "probes.csv").write_text("edited by the user")
    (d / "notes.txt").write_text("mine")
    od = outdir.claim(d, "run", mpsjax.load_config(SWIRL, SETS), writes=("summary.json",))
    od.clear()
    assert sorted(p.name for p in d.iterdir()) == [outdir.MARKER, "notes.txt", "probes.csv"]
    assert (d / "probes.csv").read_text() == "edited by the user"
