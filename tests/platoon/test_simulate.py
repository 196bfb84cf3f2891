"""The simulation loop: outcomes, feedback switch, collisions, determinism, scopes, monitors."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.config import (
    EstimatorConfig,
    PathSpec,
    PlatoonSpec,
    ScenarioConfig,
    load_scenario,
)
from platoon.guidance import Guidance, dynamic_separation
from platoon.loader import load_functions
from platoon.simulate import initial_states, simulate


def _small(**kw):
    base = dict(platoons=(PlatoonSpec(agents=3, path=PathSpec("figure8")),), duration_s=8.0)
    base.update(kw)
    return ScenarioConfig(**base)


@pytest.mark.parametrize("accel", ["off", 3.0])
def test_leader_stop_upstream_collides_downstream_does_not(accel):
    out = {}
    for law in ("upstream", "downstream"):
        cfg = load_scenario("leader-stop", {"guidance.velocity": law, "duration_s": 27.0,
                                            "limits.accel_mps2": accel})
        out[law] = simulate(cfg).summary()
    assert out["upstream"]["collisions"] >= 1
    assert out["upstream"]["min_separation_m"] < 5.0
    assert out["downstream"]["collisions"] == 0
    assert out["downstream"]["min_separation_m"] > 30.0


def test_collision_reported_without_crash():
    # Three agents started on top of each other (spacing 1e-9 m): a collision from t = 0.
    cfg = _small(platoons=(PlatoonSpec(agents=3, spacing_m=1e-9, path=PathSpec("figure8")),),
                 duration_s=3.0)
    with np.errstate(divide="raise", invalid="raise"):
        res = simulate(cfg)
    s = res.summary()
    assert s["collisions"] == 3
    assert all(c["t_s"] == 0.0 for c in s["collision_events"])
    assert s["min_separation_m"] < 1.0
    ds = res.dataset
    assert np.isfinite(ds.x_true.values).all()
    assert np.isfinite(ds.v_cmd.values[:-1]).all() and np.isfinite(ds.omega_cmd.values[:-1]).all()


def test_same_seed_bit_identical_other_seed_differs():
    cfg = _small()
    a, b = simulate(cfg, seed=5).dataset, simulate(cfg, seed=5).dataset
    c = simulate(cfg, seed=6).dataset
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert not np.array_equal(a.x_est.values, c.x_est.values)


@pytest.mark.parametrize("feedback", ["estimate", "truth"])
def test_controller_flies_on_the_chosen_state(feedback):
    # The recorded commands are Algorithm 1 evaluated on the estimate (or the truth) of the
    # same step; recomputed here from the stored states.
    cfg = _small(estimator=EstimatorConfig(feedback=feedback), duration_s=4.0)
    ds = simulate(cfg, seed=3).dataset
    g = Guidance.from_config(load_functions(), cfg.guidance, cfg.limits)
    active = ds.active.values.astype(bool)
    for k in (0, 7, 23):
        x = (ds.x_est if feedback == "estimate" else ds.x_true).values[k]
        cmd = g.commands(x, active, r_d=ds.r_d.values[k], v_d=np.array([30.0]),
                         leader_target=np.array([True]), x_target=ds.x_target.values[k])
        assert_allclose(cmd.v, ds.v_cmd.values[k], rtol=1e-12, atol=1e-12)
        assert_allclose(cmd.omega, ds.omega_cmd.values[k], rtol=1e-12, atol=1e-12)
    other = ds.x_true if feedback == "estimate" else ds.x_est
    cmd = g.commands(other.values[23], active, r_d=ds.r_d.values[23], v_d=np.array([30.0]),
                     leader_target=np.array([True]), x_target=ds.x_target.values[23])
    assert not np.allclose(cmd.omega, ds.omega_cmd.values[23], rtol=1e-9, atol=1e-9)


def test_direct_leader_flies_the_commanded_circle():
    # Direct mode, constant omega_d, no process noise: the truth is a circle of v/omega.
    omega_dps = 6.0
    cfg = _small(platoons=(PlatoonSpec(agents=1, leader="direct", omega_d_dps=omega_dps,
                                       path=PathSpec("straight")),),
                 estimator=EstimatorConfig(process_noise=False), duration_s=20.0)
    ds = simulate(cfg).dataset
    w = np.radians(omega_dps)
    R = 30.0 / w
    t = ds.time.values
    x0 = initial_states(cfg)[0][0, 0]
    expect = np.column_stack([x0[0] + R * np.sin(w * t), x0[1] + R * (1 - np.cos(w * t))])
    assert_allclose(ds.x_true.values[:, 0, 0, :2], expect, rtol=0, atol=0.05)


def test_dynamic_separation_follows_eq12():
    cfg = load_scenario("separation", {"duration_s": 30.0, "platoons.agents": 3})
    ds = simulate(cfg).dataset
    g = cfg.guidance
    expect = dynamic_separation(ds.p_max.values[:, 0], g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)
    assert_allclose(ds.r_d.values[:, 0], expect, rtol=1e-12, atol=1e-12)
    assert ds.r_d.values[-1, 0] > ds.r_d.values[0, 0]


def test_fleet_scope_and_padded_platoons():
    platoons = (PlatoonSpec(agents=3, path=PathSpec("circle", radius_m=200.0)),
                PlatoonSpec(agents=2, path=PathSpec("circle", radius_m=240.0)))
    cfg = _small(platoons=platoons, estimator=EstimatorConfig(scope="fleet"), duration_s=5.0)
    res = simulate(cfg)
    ds = res.dataset
    assert ds.sizes["estimator"] == 1 and ds.sizes["platoon"] == 2 and ds.sizes["agent"] == 3
    assert np.isnan(ds.x_est.values[:, 1, 2]).all()  # padding slot never read
    assert len(res.summary()["agents"]) == 5
    assert (ds.nis_dof.values > 0).all()


class _Counter:
    def __init__(self):
        self.calls, self.last = 0, None

    def step(self, t, x_true, active):
        self.calls += 1
        self.last = (t, x_true.shape, active.shape)

    def report(self):
        return {"calls": self.calls}


def test_monitors_called_every_step_and_reported():
    m = _Counter()
    cfg = _small(duration_s=2.0)
    res = simulate(cfg, monitors=[m])
    assert m.calls == cfg.n_steps
    assert_allclose(m.last[0], 2.0, rtol=1e-12, atol=1e-12)
    assert res.monitors == [{"monitor": "_Counter", "report": {"calls": cfg.n_steps}}]
    with pytest.raises(TypeError, match="monitors must have"):
        simulate(cfg, monitors=[object()])


def test_bad_arguments():
    with pytest.raises(TypeError, match="ScenarioConfig"):
        simulate({"duration_s": 1})
    for bad in (-1, 2**64, 1.5, True):
        with pytest.raises(ValueError, match=r"seed must be an integer from 0 to 2\*\*64 - 1"):
            simulate(_small(), seed=bad)


def test_memory_refused_before_any_work(monkeypatch):
    # The Python API refuses like the command line, before the generated functions are touched.
    from platoon import memory
    from platoon import simulate as sim_module

    cfg = _small()
    need = memory.estimate_memory(cfg).total
    monkeypatch.setattr(memory, "available_memory", lambda: need - 1)

    class _Untouchable:
        def __getattr__(self, name):
            raise AssertionError(f"functions.{name} used before the memory check")

    with pytest.raises(memory.InsufficientMemoryError, match="this run needs about"):
        sim_module.simulate(cfg, functions=_Untouchable())


def test_estimator_consistent_on_straight_line_with_model_truth():
    # With the truth integrated as the EKF models it (Euler), the x-y NEES averages near its
    # 2 degrees of freedom; a loose interval, the samples are correlated in time.
    cfg = _small(platoons=(PlatoonSpec(agents=3, path=PathSpec("straight")),), duration_s=60.0,
                 truth_integrator="euler")
    nees = [np.nanmean(simulate(cfg, seed=s).dataset.nees_xy.values) for s in range(4)]
    assert 1.0 < np.mean(nees) < 3.5


def test_progress_bar_goes_to_stderr(capsys):
    res = simulate(_small(duration_s=1.0), progress=True)
    err = capsys.readouterr().err
    assert "step" in err and res.dataset.sizes["time"] == 11


def test_records_derived_after_the_loop_match_direct_computation():
    # NEES, separations, minimum separation and collision times are computed from the
    # recorded states after the loop; here recomputed per step, independently.
    platoons = (PlatoonSpec(agents=4, path=PathSpec("circle", radius_m=200.0)),
                PlatoonSpec(agents=2, spacing_m=0.5, path=PathSpec("circle", radius_m=260.0)))
    cfg = _small(platoons=platoons, duration_s=3.0, collision_distance_m=1.0)
    res = simulate(cfg, seed=2)
    ds = res.dataset
    active = ds.active.values.astype(bool)
    xt, xe = ds.x_true.values, ds.x_est.values
    T1, B, n, _ = xt.shape
    for k in (0, 7, T1 - 1):
        for b in range(B):
            for i in range(n):
                if not active[b, i]:
                    assert np.isnan(ds.nees_xy.values[k, b, i]) and np.isnan(xe[k, b, i]).all()
                    continue
                P = np.array([[ds.variance_px.values[k, b, i], ds.covariance_pxpy.values[k, b, i]],
                              [ds.covariance_pxpy.values[k, b, i], ds.variance_py.values[k, b, i]]])
                e = xt[k, b, i, :2] - xe[k, b, i, :2]
                assert_allclose(ds.nees_xy.values[k, b, i], e @ np.linalg.solve(P, e), rtol=1e-9, atol=1e-12)
                if i:
                    assert_allclose(ds.separation.values[k, b, i],
                                    np.linalg.norm(xt[k, b, i, :3] - xt[k, b, i - 1, :3]), rtol=1e-12, atol=1e-12)
            m = int(active[b].sum())
            d = [np.linalg.norm(xt[k, b, i, :3] - xt[k, b, j, :3]) for i in range(m) for j in range(i + 1, m)]
            assert_allclose(ds.min_separation.values[k, b], min(d), rtol=1e-12, atol=1e-12)
    # The close pair of platoon 1 collides at t = 0; platoon 0 never.
    dist = np.linalg.norm(xt[:, 1, 0, :3] - xt[:, 1, 1, :3], axis=-1)
    first = int(np.argmax(dist < 1.0))
    assert res.collisions == [{"platoon": 1, "agents": [0, 1], "t_s": first * cfg.dt_s}]
    assert np.isnan(ds.v_cmd.values[:, 1, 2:]).all() and np.isnan(ds.v_cmd.values[-1]).all()
    assert np.isfinite(ds.v_cmd.values[:-1, 0]).all()
