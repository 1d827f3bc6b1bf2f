"""`mpsjax calibrate`: a fit of alpha, beta from a poor start against a twin run (alpha = 3,
beta = 2) lowers the loss >= 2x, agrees in alpha from a second start, resumes exactly from its
orbax checkpoint, and reports bad settings as one-line errors.  Tiny swirl (l0 = 0.1 m, 36 steps,
the same problem as tests/test_gradients.py)."""
import json
from pathlib import Path

import numpy as np
import pytest

import mpsjax
from mpsjax import calibration as cal
from mpsjax.cli import main

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "calibrate_swirl2d.yaml")
TINY = ["particles.spacing=0.1", "time.t_end=0.1", "pressure.tolerance=1.0e-12",
        "calibration.reference=run"]  # the twin run (alpha = 3, beta = 2) of the config
# Adam, as measured in docs/gradients.md (the config ships grid + levenberg_marquardt)
ITER = ["calibration.iterations=24", "calibration.optimizer=adam", "calibration.grid=0",
        "calibration.learning_rate=0.4"]


def start(alpha, beta):
    return ("calibration.parameters={anticlustering.alpha: {initial: %r, lower: 0, upper: 10}, "
            "anticlustering.beta: {initial: %r, lower: 0, upper: 10}}" % (alpha, beta))


def sets(*items):
    return [a for s in items for a in ("--set", s)]


@pytest.fixture(scope="module")
def poor_start(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "poor"
    rc = main(["calibrate", CONFIG, "--out", str(out), "--quiet",
               *sets(*TINY, *ITER, start(0.1, 0.1))])
    assert rc == 0
    return out, json.loads((out / "calibration.json").read_text())


def test_calibration_from_a_poor_start_lowers_the_loss(poor_start):
    out, res = poor_start
    hist = res["loss_history"]
    assert len(hist) == 25 and hist[0] == pytest.approx(res["loss_initial"], rel=1e-12)
    assert res["params_initial"] == {"anticlustering.alpha": 0.1, "anticlustering.beta": 0.1}
    assert res["loss_final"] == min(hist) <= 0.5 * hist[0], hist
    a = res["params_final"]["anticlustering.alpha"]
    assert 1.5 < a < 4.5, res["params_final"]   # the twin run's alpha is 3
    for f in ("history.csv", "calibration.png", "config.yaml"):
        assert (out / f).stat().st_size > 0
    rows = (out / "history.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,loss,anticlustering.alpha,anticlustering.beta")
    assert len(rows) == 26


def test_calibration_is_stable_from_another_start(poor_start, tmp_path):
    _, res1 = poor_start
    cfg = mpsjax.load_config(CONFIG, TINY + ITER + [start(8.0, 6.0)])
    res2 = cal.calibrate(cfg, tmp_path)
    assert res2["loss_final"] <= 0.5 * res2["loss_history"][0]
    a1 = res1["params_final"]["anticlustering.alpha"]
    a2 = res2["params_final"]["anticlustering.alpha"]
    # alpha is identified within 25%; beta is only weakly identified by the centre pressure on
    # this tiny problem (docs/gradients.md), so it is not compared
    assert abs(a1 - a2) <= 0.25 * max(a1, a2), (a1, a2)


def test_resume_from_checkpoint_continues_exactly(poor_start, tmp_path):
    _, full = poor_start
    cfg = mpsjax.load_config(CONFIG, TINY + ITER + [start(0.1, 0.1)])

    class Stop(Exception):
        pass

    def stop_at_5(line):
        if line.startswith("iteration   5"):
            raise Stop

    with pytest.raises(Stop):
        cal.calibrate(cfg, tmp_path, log=stop_at_5)
    assert not (tmp_path / "calibration.json").exists()
    res = cal.calibrate(cfg, tmp_path)
    assert res["resumed_from_iteration"] == 5
    assert res["loss_history"] == pytest.approx(full["loss_history"], rel=1e-10)
    assert res["params_final"] == pytest.approx(full["params_final"], rel=1e-10)
    other = mpsjax.load_config(CONFIG, TINY + ITER + [start(0.2, 0.1)])
    with pytest.raises(mpsjax.ConfigError, match="different calibration config"):
        cal.calibrate(other, tmp_path)


@pytest.mark.parametrize("setting, message", [
    ("calibration.parameters={particles.spacing: {}}", "particles.spacing: not a differentiable"),
    ("calibration.parameters={anticlustering.alpha: {initial: 20, upper: 10}}",
     "anticlustering.alpha.initial: 20 must lie strictly inside"),
    ("calibration.parameters={anticlustering.alpha: {start: 1}}", "alpha.start: unknown key"),
    ("calibration.optimizer=sgd", "calibration.optimizer: must be one of"),
    ("calibration.reference=exact", "calibration.reference: expected 'run' or 'vof:<name>'"),
    ("calibration.reference=vof:nosuch", "calibration.reference: no VOF reference 'nosuch'"),
    ("calibration.probe=p_nowhere", "calibration.probe: scene swirl2d has no probe"),
])
def test_bad_calibration_settings_are_one_line_errors(setting, message, tmp_path, capsys):
    rc = main(["calibrate", CONFIG, "--out", str(tmp_path), "--quiet", *sets(*TINY, setting)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and message in err, err


class _Rosenbrock:
    """A stand-in for calibration.Problem with the least squares r = (10 (b - a^2), 1 - a):
    J = sum r^2 has its minimum 0 at (1, 1) at the end of a curved valley."""

    calls = 0

    def jacobian(self, values):
        a, b = float(values["a"]), float(values["b"])
        self.calls += 1
        r = np.array([10.0 * (b - a * a), 1.0 - a])
        return float(r @ r), r, {"a": np.array([-20.0 * a, -1.0]), "b": np.array([10.0, 0.0])}, {}

    def loss(self, values):
        return self.jacobian(values)[0], {}


def test_levenberg_marquardt_follows_a_curved_valley_with_a_trust_radius():
    """calibration.optimizer: levenberg_marquardt on a least squares whose Gauss-Newton step
    overshoots: the loss of the accepted iterates never rises, no unbounded variable moves by
    more than learning_rate per iteration, and it reaches the minimum."""
    prob = _Rosenbrock()
    bounds = [cal.Bound(None, None, 1.0)] * 2
    lm = cal.LevenbergMarquardt({"damping": 1e-2, "learning_rate": 0.5}, prob, ["a", "b"], bounds)
    z = np.array([-1.2, 1.0])
    state, accepted, rejected = lm.init(z), [], 0
    for _ in range(60):
        ev = lm.evaluate(z)
        best = float(state["loss"])
        z_new, state = lm.update(z, ev, state)
        if ev.loss < best:
            accepted.append(ev.loss)
        else:
            rejected += 1
        assert np.max(np.abs(np.asarray(z_new) - np.asarray(state["z"]))) <= 0.5 + 1e-12
        z = z_new
    assert accepted == sorted(accepted, reverse=True) and rejected > 0
    assert float(state["loss"]) < 1e-12 and np.allclose(np.asarray(state["z"]), 1.0, atol=1e-6)


def test_grid_stage_starts_the_fit_at_the_lowest_grid_point():
    """calibration.grid = n: J at the initial values and at the n^P midpoints of the bounds;
    the fit starts at the lowest (here the grid point nearest the minimum (1, 1))."""
    spec = {"a": (-1.2, cal.Bound(-2.0, 2.0, 1.0)), "b": (1.0, cal.Bound(-2.0, 2.0, 1.0))}
    z, grid = cal.grid_start(_Rosenbrock(), spec, 4, np.float64)
    assert len(grid) == 1 + 16 and grid[0]["a"] == -1.2
    assert sorted({g["a"] for g in grid[1:]}) == [-1.5, -0.5, 0.5, 1.5]
    best = min(grid, key=lambda g: g["loss"])
    assert (best["a"], best["b"]) == (0.5, 0.5)
    assert [b.value(zi) for zi, (_, b) in zip(z, spec.values())] == pytest.approx([0.5, 0.5])
    with pytest.raises(mpsjax.ConfigError, match="calibration.grid: parameter a needs both"):
        cal.grid_start(_Rosenbrock(), {"a": (1.0, cal.Bound(0.0, None, 1.0))}, 3, np.float64)
