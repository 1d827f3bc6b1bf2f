"""mpsjax.driver: the one time loop.  Its step-size rules; and the coupled jet (liquid + gas +
inflow) getting what every other scene gets from it: the progress bar, snapshots at the output
times, the r* check (``neighbors.still_valid``) with a redo, the n*/n0 detector and 'diverged'
for non-finite values.  (Checkpoint + resume of the jet: tests/test_checkpoint.py.)"""
import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import mpsjax
from mpsjax import driver, io as mio, neighbors

ROOT = Path(__file__).resolve().parents[1]
JET = str(ROOT / "configs" / "jet2d.yaml")
# a small, short jet: 20 steps of 5e-7 s in chunks of 5; snapshots every 5 steps (the chunk and
# sizes of tests/test_checkpoint.py's jet: one compiled chunk for both through the suite's cache)
SMALL_JET = ["time.t_end=1e-5", "time.chunk=5", "output.interval=2.5e-6", "output.plots=false",
             "geometry.box_length=1e-3", "geometry.box_height=1e-3", "checkpoint.every_minutes=0"]


def _swirl():
    return mpsjax.build(mpsjax.load_config(ROOT / "configs/swirl2d.yaml", ["particles.spacing=0.1"]))


def test_courant_rule_lands_on_the_stop_with_the_last_two_steps_sharing_the_remainder():
    b = _swirl()
    rule = driver.courant_rule(b.model)
    dt, limit = (float(v) for v in rule(b.params, b.state, 1e9))
    umax = float(driver.fluid_speed(b.state))
    assert limit == pytest.approx(b.model.courant * b.model.spacing / umax, rel=1e-14)
    assert dt == min(limit, b.model.dt_max)
    for rem, want in ((0.5 * dt, 0.5 * dt), (dt, dt), (1.5 * dt, 0.75 * dt), (3 * dt, dt)):
        got = float(rule(b.params, b.state, float(b.state.time) + rem)[0])
        assert got == pytest.approx(want, rel=1e-12), (rem / dt, got / dt)


def test_fixed_rule_keeps_its_dt_and_shortens_only_the_step_before_a_stop():
    b = _swirl()
    rule = driver.fixed_rule(1e-3)
    for rem, want in ((5e-3, 1e-3), (1e-3 * (1 + 1e-12), 1e-3), (1e-3 * (1 - 1e-12), 1e-3),
                      (4e-4, 4e-4)):
        dt, limit = rule(b.params, b.state, rem)
        assert float(dt) == want and float(limit) == np.inf
    dt = driver.chunked_dt(b.model, 0.0, 1.0, t_end=0.1, length=7)
    n = 0.1 / (7 * dt)
    assert dt <= b.model.courant * b.model.spacing and abs(n - round(n)) < 1e-9


def test_jet_gets_progress_output_times_and_the_r_star_check(tmp_path, monkeypatch, capsys):
    """The coupled jet through mpsjax.run: a progress bar; snapshots at t = 0, every
    output.interval (inside the one 20-step chunk) and at the end; r* outside the list (here:
    reported for the first, tighter skin) redoes the chunk with 1.5 x the skin."""
    first_skin = {}
    real = neighbors.still_valid

    def still_valid(nbrs, position, active):   # invalid for the first list's skin only
        first_skin.setdefault("skin", nbrs.skin)
        ok = real(nbrs, position, active)
        return ok & (nbrs.skin > first_skin["skin"])

    monkeypatch.setattr(neighbors, "still_valid", still_valid)
    cfg = mpsjax.load_config(JET, SMALL_JET)
    s = mpsjax.run(cfg, tmp_path, progress=True)
    assert s["status"] == "completed", s["reason"]
    assert s["steps"] == 20 and s["neighbor_reallocations"] == 1
    err = capsys.readouterr().err
    assert "jet2d" in err and "1e-05/1e-05 s" in err          # the tqdm bar reached t_end
    times = [t for t, _ in mio.read_pvd(tmp_path / "particles.pvd")]
    np.testing.assert_allclose(times, [0, 2.5e-6, 5e-6, 7.5e-6, 1e-5], rtol=1e-12, atol=1e-18)
    assert (tmp_path / "gas.vti").exists()


def test_jet_detector_reports_n_ratio_and_non_finite_values_as_diverged():
    cfg = mpsjax.load_config(JET, SMALL_JET + ["divergence.n_ratio_max=1.0001"])
    res = mpsjax.simulate(cfg)
    assert res.status == "diverged" and "n*/n0 above divergence.n_ratio_max" in res.reason
    assert res.steps == len(res.rows["time"]) and res.rows["n_ratio_max"][-1] > 1.0001
    b = mpsjax.build(mpsjax.load_config(JET, SMALL_JET))
    i = int(np.nonzero(np.asarray(b.state.active & (b.state.kind == 0)))[0][0])
    b = dataclasses.replace(b, state=b.state.replace(velocity=b.state.velocity.at[i, 0].set(jnp.nan)))
    res = mpsjax.simulate(b)
    assert res.status == "diverged" and res.reason == driver.REASONS[driver.NONFINITE]
    assert res.steps == 1


def test_detector_reports_a_fluid_that_came_apart_as_diverged():
    """Every fluid particle flagged free surface (no NaN, p = 0 everywhere: the disintegrated
    swirl3d cube of docs/method_notes.md) ends the run as diverged, at the first such step (the
    intact patch, interior particles flagged -1, runs on: every completed run of the suite)."""
    b = _swirl()
    short = dataclasses.replace(b, limits=dataclasses.replace(b.limits, t_end=2e-3))
    apart = dataclasses.replace(short, state=b.state.replace(position=3.0 * b.state.position))
    res = mpsjax.simulate(apart)
    assert res.status == "diverged" and res.reason == driver.REASONS[driver.APART]
    assert res.steps == 1 and np.all(np.asarray(res.state.pressure) == 0)
