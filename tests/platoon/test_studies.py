"""Single-platoon studies of :mod:`platoon.studies` (the claims are in test_claims_single.py)."""
import json

import numpy as np
import pytest
import xarray as xr

from platoon import studies


def test_convergence_metrics_on_a_known_signal():
    class _R:  # minimal stand-in with the dataset fields convergence_metrics reads
        pass

    t = np.arange(0, 100.1, 0.1)
    e = np.zeros((t.size, 1, 3))
    e[:, 0, 1] = 5.0 * np.exp(-t / 5.0)      # crosses 1 m at t = 5 ln 5
    e[:, 0, 2] = np.where(t < 20, 3.0, -0.5)  # other side after 20 s: overshoot 0.5 m
    r = _R()
    r.dataset = xr.Dataset({"cross_track": (("time", "platoon", "agent"), e)}, coords={"time": t})
    m = studies.convergence_metrics(r)
    np.testing.assert_allclose(m["settle_s"], 20.0, rtol=0, atol=0.11)
    np.testing.assert_allclose(m["overshoot_m"], 0.5, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(m["tail_steady_m"], 0.5, rtol=1e-12, atol=1e-12)
    steady = np.concatenate([e[t >= 60, 0, 1], e[t >= 60, 0, 2]])
    np.testing.assert_allclose(m["rms_steady_m"], np.sqrt(np.mean(steady ** 2)), rtol=1e-12, atol=0)


def test_gps_gap_study_keeps_finished_cases(tmp_path, monkeypatch):
    real = studies.simulate
    calls = []

    def flaky(cfg, **kw):
        calls.append(cfg.sensors.gps_interval_s)
        if len(calls) == 2:
            raise RuntimeError("interrupted")
        return real(cfg, **kw)

    monkeypatch.setattr(studies, "simulate", flaky)
    with pytest.raises(RuntimeError, match="interrupted"):
        studies.gps_gap_study((1, 2), (2.0, 4.0), duration_s=5.0, out_dir=tmp_path)
    table = json.loads((tmp_path / "gps_gap.json").read_text())
    assert table["finished_intervals_s"] == [2.0]
    assert np.isfinite(np.array(table["p_max_m2"])[:, 0]).all()
    assert (tmp_path / "interval_2s.nc").is_file() and not (tmp_path / "interval_4s.nc").exists()


def test_gps_gap_study_rejects_bad_input():
    with pytest.raises(ValueError, match="agents must be platoon sizes"):
        studies.gps_gap_study((0,), (1.0,))
    with pytest.raises(ValueError, match="intervals must be GPS intervals"):
        studies.gps_gap_study((1,), (0.0,))
