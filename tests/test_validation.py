"""Hostile input (issue 17, kinds 2-4): the one validation function (config.validate, reached
through load_config, mpsjax check / run, mpsjax.build, sweeps, calibrate) refuses every bad
setting with a one-line ConfigError naming the key, never another exception; the resource
estimate (mpsjax.resources) counts what the builders build and refuses a run that does not fit.

Property-based part: hypothesis mutates the shipped configs (wrong types, NaN/inf, out-of-range
values, unknown keys, repeated effects, random YAML); the first small one that passes is built."""
import contextlib
import copy
import io
import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

import mpsjax
from mpsjax import cli, resources
from mpsjax.config import DEFAULTS, ConfigError, estimate, load_config, read_config
from mpsjax.errors import SizeWarning
from mpsjax.scenes import SCENES

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
SHIPPED = {p.stem: yaml.safe_load(p.read_text()) for p in CONFIGS}


def _leaves(schema, prefix=""):
    for k, v in schema.items():
        if isinstance(v, dict) and k != "geometry":
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


SCHEMA_KEYS = sorted(set(_leaves(DEFAULTS)) - {"geometry"}
                     | {f"geometry.{k}" for s in SCENES.values() for k in s.geometry})
KNOWN_PATHS = set(SCHEMA_KEYS) | set(DEFAULTS) | {"config"}

BAD = st.sampled_from([math.nan, math.inf, -math.inf, "nan", "inf", "-inf", 10 ** 400, -1, 0,
                       -1e300, 1e300, True, "", "abc", [], [1, 2], [[1]], {"a": 1}, {}, None])
ANY = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                   lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=4), c,
                                                                       max_size=3), max_leaves=6)


def _set(data, key, value):
    node = data
    *secs, last = key.split(".")
    for s_ in secs:
        if not isinstance(node.get(s_), dict):
            node[s_] = {}
        node = node[s_]
    node[last] = value


def _check_message(e, key=None, edited=()):
    """One line that begins with a setting's path (a known one, or one the test wrote)."""
    msg = str(e)
    assert "\n" not in msg, msg
    head = msg.split(":", 1)[0]
    written = {".".join(k.split(".")[:i]) for k in edited for i in range(1, 4)}
    assert head in KNOWN_PATHS | written or head.startswith(("geometry.", "calibration.truth.")), msg
    if key is not None:
        assert key in msg, (key, msg)


_built = []


def _validate(data, key=None, edited=()):
    """load_config on data: validates, or a ConfigError naming the key; a few small valid
    configs are also built (mpsjax.build)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SizeWarning)
        warnings.simplefilter("ignore", FutureWarning)
        try:
            cfg = load_config(data=data)
        except ConfigError as e:
            _check_message(e, key, edited)
            return None
        if not _built and estimate(cfg).particles <= 600 and "gas" not in (cfg["effects"] or []):
            # the suite's compilation cache, not a generated directory name in the checkout
            cfg["runtime"]["compilation_cache"] = None
            _built.append(mpsjax.build(cfg))
    return cfg


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(SHIPPED)), key=st.sampled_from(SCHEMA_KEYS), value=BAD)
def test_a_bad_value_of_any_setting_is_refused_naming_it_or_valid(name, key, value):
    data = copy.deepcopy(SHIPPED[name])
    _set(data, key, value)
    if isinstance(value, float) and not math.isfinite(value) or value == 10 ** 400:
        with pytest.raises(ConfigError) as e:      # NaN / inf / beyond float: never accepted
            load_config(data=data)
        _check_message(e.value, key)
        return
    _validate(data, key if not key.startswith("geometry.") else None)


@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(SHIPPED)),
       edits=st.lists(st.tuples(st.sampled_from(SCHEMA_KEYS + ["nosuch.key", "fluid.densty",
                                                               "effects", "gravity"]), ANY),
                      min_size=1, max_size=3),
       repeat=st.booleans())
def test_random_mutations_validate_or_are_one_line_config_errors(name, edits, repeat):
    data = copy.deepcopy(SHIPPED[name])
    for key, value in edits:
        _set(data, key, value)
    if repeat and isinstance(data.get("effects"), list) and data["effects"]:
        data["effects"] = data["effects"] + data["effects"][:1]
    cfg = _validate(data, edited=[k for k, _ in edits])
    if repeat and cfg is not None and data.get("effects"):
        pytest.fail(f"repeated effects accepted: {data['effects']}")


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(text=st.one_of(st.text(max_size=60), st.binary(max_size=40).map(lambda b: b.decode("latin-1")),
                      st.sampled_from(["a: 1\na: 2\n", "scene: swirl2d\nscene: swirl3d\n",
                                       "- 1\n- 2\n", "{", "scene: !!python/object:os.system x\n",
                                       "scene: swirl2d\nfluid: {density: 1, density: 2}\n",
                                       "? [a, b]\n: 1\n", "1: 2\n", "\x00\x01"])))
def test_random_yaml_files_load_or_are_one_line_config_errors(text):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "c.yaml"
        p.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            data = read_config(p)
        except ConfigError as e:
            assert "\n" not in str(e) and str(e).startswith("config: ")
            return
        if isinstance(data, dict):
            _validate(data, edited=[str(k) for k in data])


@pytest.mark.parametrize("name", sorted({p.stem for p in CONFIGS}))
def test_every_geometry_key_at_extremes(name):
    """Each geometry key of the scene at 1e300, 1e-300, -1 and 1e6: validates or a one-line
    ConfigError naming a key (it used to overflow or ask numpy for 1e301 points)."""
    scene = SCENES[SHIPPED[name]["scene"]]
    for key in scene.geometry:
        for v in (1e300, 1e-300, -1.0, 1e6):
            data = copy.deepcopy(SHIPPED[name])
            _set(data, f"geometry.{key}", v)
            _validate(data)
    for key, v in (("time.t_end", 1e300), ("time.t_end", 1e-300), ("output.interval", 1e-300)):
        data = copy.deepcopy(SHIPPED[name])
        _set(data, key, v)
        _validate(data)


def _main(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as e:
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile")
    (d / "binary.yaml").write_bytes(bytes(range(256)))
    (d / "dup.yaml").write_text("scene: swirl2d\nfluid:\n  density: 1000\n  density: 2000\n")
    (d / "list.yaml").write_text("scene: [swirl2d]\n")
    (d / "nested.yaml").write_text("scene: swirl2d\neffects: [[gravity], {a: 1}]\n")
    (d / "adir").mkdir()
    return d


# (argv, exit status, what stderr names); F: the files fixture's folder
CASES = [  # kind 2: silently wrong
    (["check", "configs/swirl2d.yaml", "--set", "fluid.density=inf"], 2, "fluid.density"),
    (["run", "configs/swirl2d.yaml", "--set", "fluid.density=inf", "--out", "F/run1"], 2,
     "fluid.density"),
    (["check", "configs/hydrostatic2d.yaml", "--set", "effects=[gravity, gravity, walls]"], 2,
     "effects: gravity listed more than once"),
    (["check", "F/dup.yaml"], 2, "duplicate key 'density'"),
    (["check", "configs/swirl2d.yaml", "--set", "anticlustering.beta=nan"], 2,
     "anticlustering.beta"),
    (["check", "configs/jet2d.yaml", "--set", "gas.sponge_rate=inf"], 2, "gas.sponge_rate"),
    (["check", "configs/swirl2d.yaml", "--set", "gravity=[0, .nan]"], 2, "gravity"),
    # kind 3: bad types and bytes
    (["check", "F/binary.yaml"], 2, "not a text file"),
    (["check", "F/adir"], 2, "is a directory"),
    (["check", "F/list.yaml"], 2, "scene: expected a scene name"),
    (["check", "F/nested.yaml"], 2, "effects: expected effect names"),
    (["check", "configs/swirl2d.yaml", "--set", "geometry=1"], 2, "geometry"),
    (["check", "configs/swirl2d.yaml", "--set", "geometry.length=nan"], 2, "geometry.length"),
    (["check", "configs/jet3d.yaml", "--set", "gas.boundaries=[outflow, 3, wall]"], 2,
     "gas.boundaries"),
    (["check", "configs/swirl2d.yaml", "--set", "pressure.surface_detection=[a]"], 2,
     "pressure.surface_detection"),
    (["check", "configs/swirl2d.yaml", "--set", "time.chunk=1e400"], 2, "time.chunk"),
    (["check", "configs/swirl2d.yaml", "--set", "collision.restitution=0.5"], 2,
     "collision.restitution: is set but 'collision' is not in effects"),
    (["check", "configs/swirl3d.yaml", "--set", "collision.distance_ratio=0"], 2,
     "collision.distance_ratio"),
    # kind 4: resources
    (["check", "configs/swirl3d.yaml", "--set", "particles.spacing=0.006"], 2, "particles.spacing"),
    (["check", "configs/swirl3d.yaml", "--set", "particles.spacing=0.02", "--set",
      "limits.max_memory_gb=1"], 2, "particles.spacing: 1.33e+05 particles needs"),
    (["check", "configs/jet3d.yaml", "--set", "gas.cells_per_mm=1000"], 2, "gas.cells_per_mm"),
    (["run", "configs/jet3d.yaml", "--set", "time.t_end=1", "--out", "F/run2"], 2, "time.t_end"),
    (["check", "configs/swirl2d.yaml", "--set", "output.interval=1e-7"], 0,
     "warning: output.interval: 5000001 snapshot files"),
    (["check", "configs/swirl2d.yaml", "--set", "time.t_end=1000"], 0, "warning: time.t_end"),
    (["sweep", "configs/swirl2d.yaml", "--out", "F/sw", "--param", "fluid.density=1:2:1e9"], 2,
     "--param fluid.density: 1000000000 values"),
    (["sweep", "configs/swirl2d.yaml", "--out", "F/sw", "--param", "fluid.density=1:2:100000"], 2,
     "sweep.batch"),
]


@pytest.mark.parametrize("argv,status,needle", CASES, ids=[" ".join(c[0][1:])[:60] for c in CASES])
def test_hostile_examples_through_the_cli(files, argv, status, needle):
    argv = [a.replace("F/", f"{files}/") if a.startswith("F/") else a for a in argv]
    rc, out, err = _main(argv)
    assert rc == status, (out, err)
    assert needle in err and "Traceback" not in err
    if status == 2:
        assert len(err.strip().splitlines()) == 1, err
    if status == 2:  # refused before anything is written: no --out directory
        outs = [b for a, b in zip(argv, argv[1:]) if a == "--out"]
        assert not any(Path(o).exists() for o in outs), outs


def test_calibrate_refuses_a_rollout_that_does_not_fit(tmp_path):
    """A limit between one run's estimate and the rollout's: the run would pass, calibrate is
    refused naming calibration.chunk, before anything is built or written."""
    cfg = load_config(ROOT / "configs" / "calibrate_swirl2d.yaml")
    est = estimate(cfg)
    need = resources.rollout_bytes(est, cfg["calibration"]["chunk"])
    assert need > est.bytes
    gb = (est.bytes + need) / 2e9
    rc, out, err = _main(["calibrate", "configs/calibrate_swirl2d.yaml", "--out",
                          str(tmp_path / "cal"), "--set", f"limits.max_memory_gb={gb!r}"])
    assert rc == 2 and err.startswith("mpsjax: error: calibration.chunk: the rollout of")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "cal").exists()


def test_check_prints_the_estimate():
    rc, out, err = _main(["check", "configs/swirl3d.yaml"])
    assert rc == 0 and "resources: 9261 particles" in out and "120 neighbour slots" in out


@pytest.mark.parametrize("config", [p.name for p in CONFIGS])
def test_scene_size_counts_what_the_builder_builds(config):
    """Scene.size (no particles built) gives the builder's particles, inflow slots, gas cells and
    velocity scale exactly; walled scenes also with another r_e (more wall layers)."""
    walled = "walls" in SCENES[SHIPPED[config[:-5]]["scene"]].effects
    for ov in ([], ["particles.re_laplacian=3.1"])[: 2 if walled else 1]:
        cfg = load_config(ROOT / "configs" / config, ov)
        scene = SCENES[cfg["scene"]]
        data, size = scene.builder(cfg, scene), scene.size(cfg)
        assert size.particles == len(data.position)
        assert size.inactive == (0 if data.active is None else int((~np.asarray(data.active)).sum()))
        assert size.gas_cells == (math.prod(data.extra.gas.shape) if data.extra else 0)
        assert size.velocity_scale == pytest.approx(data.velocity_scale)


def test_lattice_neighbours_and_slots():
    assert resources.lattice_neighbours(2, 1.5) == 8 and resources.lattice_neighbours(3, 1.01) == 6
    # |j|^2 < 6.76: shells |j|^2 = 1, 2, 3, 4, 5, 6 hold 6, 12, 8, 6, 24, 24 points
    assert resources.lattice_neighbours(3, 2.6) == 80
    cap, tight, build = resources.neighbour_slots(3, 2.1, 0.5, 1.5)
    assert cap == 120 and tight == math.ceil(1.5 * resources.lattice_neighbours(3, 2.1))
    assert build == 9 ** 3


def test_memory_limit_falls_back_without_meminfo(monkeypatch):
    def no_file(*a, **k):
        raise OSError("no /proc")
    monkeypatch.setattr("builtins.open", no_file)
    assert resources.available_bytes() is None
    assert resources.memory_limit(None) == (None, None)
    resources.check_memory(1e18, None, "anything", "particles.spacing")   # no limit known: passes
    assert resources.memory_limit(2.0)[0] == 2e9
