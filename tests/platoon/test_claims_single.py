"""The single-platoon section of ``platoon reproduce`` (quick mode)."""
import json

import numpy as np
import pytest

from platoon.claims import single
from platoon.reproduce import VERDICTS


@pytest.fixture(scope="module")
def claims(tmp_path_factory):
    out = tmp_path_factory.mktemp("single")
    return out, single.section(out, quick=True)


def test_rows_and_figures(claims):
    out, rows = claims
    wheres = [c.where for c in rows]
    assert wheres == ["Fig. 6", "Fig. 7", "Sec. 3, Fig. 7", "Fig. 9, Eq. 12", "Fig. 12", "Fig. 13"]
    for c in rows:
        assert c.verdict in VERDICTS and c.verdict != "error", (c.where, c.toolkit)
        assert c.quantity and c.figure and (out / c.figure).is_file()
    json.dumps([c.values for c in rows], default=float)


def test_fig7_quantity_named_and_numbers_from_the_table(claims):
    out, rows = claims
    row = next(c for c in rows if c.where == "Sec. 3, Fig. 7")
    assert "standard deviation" in row.quantity and "across the track" in row.quantity
    table = json.loads((out / "gps-gap" / "gps_gap.json").read_text())
    a, iv = table["agents"], table["interval_s"]
    got = np.array(table["sigma_cross_max_m"])[a.index(1), iv.index(120.0)]
    np.testing.assert_allclose(row.values["sigma_cross_max_m"][1], got, rtol=1e-12, atol=0)
    assert (out / "gps-gap" / "interval_120s.nc").is_file()


def test_fig12_and_fig9_verdicts(claims):
    _, rows = claims
    fig12 = next(c for c in rows if c.where == "Fig. 12")
    assert fig12.verdict == "reproduced"
    assert all(v["collisions"] > 0 for k, v in fig12.values.items() if k.startswith("upstream"))
    assert all(v["collisions"] == 0 for k, v in fig12.values.items() if k.startswith("downstream"))
    fig9 = next(c for c in rows if c.where.startswith("Fig. 9"))
    assert fig9.values["simulation_follows_eq12"] is True


def test_gps_gap_study_keeps_finished_cases(tmp_path, monkeypatch):
    import platoon.simulate as sim

    real = sim.simulate
    calls = []

    def flaky(cfg, **kw):
        calls.append(cfg.sensors.gps_interval_s)
        if len(calls) == 2:
            raise RuntimeError("interrupted")
        return real(cfg, **kw)

    monkeypatch.setattr(sim, "simulate", flaky)
    with pytest.raises(RuntimeError, match="interrupted"):
        single.gps_gap_study((1, 2), (2.0, 4.0), duration_s=5.0, out_dir=tmp_path)
    table = json.loads((tmp_path / "gps_gap.json").read_text())
    assert table["finished_intervals_s"] == [2.0]
    assert np.isfinite(np.array(table["p_max_m2"])[:, 0]).all()
    assert (tmp_path / "interval_2s.nc").is_file() and not (tmp_path / "interval_4s.nc").exists()


def test_gps_gap_study_rejects_bad_input():
    with pytest.raises(ValueError, match="agents must be platoon sizes"):
        single.gps_gap_study((0,), (1.0,))
    with pytest.raises(ValueError, match="intervals must be GPS intervals"):
        single.gps_gap_study((1,), (0.0,))
