"""The single-platoon section of ``platoon reproduce`` (quick mode)."""
import json

import numpy as np
import pytest

from platoon.claims import single
from platoon.reproduce import VERDICTS

# Every test reads the quick section, run once for the module (tens of seconds).
pytestmark = pytest.mark.slow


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
    assert "sqrt(P_max)" in row.quantity and "standard deviation" in row.quantity
    table = json.loads((out / "gps-gap" / "gps_gap.json").read_text())
    a, iv = table["agents"], table["interval_s"]
    P = np.array(table["p_max_m2"])
    for n in (1, 9):
        np.testing.assert_allclose(row.values["sqrt_p_max_m"][n], np.sqrt(P[a.index(n), iv.index(120.0)]),
                                   rtol=1e-12, atol=0)
    # P is max(var px, var py): the candidate table's largest inertial variance is the same number.
    cand = row.values["figure8_candidates"]
    np.testing.assert_allclose(max(cand["variance_px_m2"]["1"], cand["variance_py_m2"]["1"]),
                               P[a.index(1), iv.index(120.0)], rtol=1e-12, atol=0)
    np.testing.assert_allclose(cand["sigma_cross_m"]["1"],
                               np.array(table["sigma_cross_max_m"])[a.index(1), iv.index(120.0)],
                               rtol=1e-12, atol=0)
    # On a straight line along x the cross-track axis is y (invariant of the path frame).
    st = row.values["straight_candidates"]
    np.testing.assert_allclose(st["sigma_cross_m"]["1"], st["sigma_py_m"]["1"], rtol=1e-9, atol=1e-9)
    assert 0 <= row.values["t_since_fix_at_max_s"][1] <= 120.0
    assert (out / "gps-gap" / "interval_120s.nc").is_file()


def test_fig6_circle_metrics(claims):
    _, rows = claims
    row = next(c for c in rows if c.where == "Fig. 6")
    m = row.values["circle_truth_feedback"]
    # Sine law: the symmetric equilibrium puts each follower on its predecessor's circle.
    assert m["sine"]["rms_steady_m"] < m["small_angle"]["rms_steady_m"]
    assert row.verdict in ("reproduced", "partly reproduced", "not reproduced")


def test_fig12_and_fig9_verdicts(claims):
    _, rows = claims
    fig12 = next(c for c in rows if c.where == "Fig. 12")
    assert fig12.verdict == "reproduced"
    assert all(v["collisions"] > 0 for k, v in fig12.values.items() if k.startswith("upstream"))
    assert all(v["collisions"] == 0 for k, v in fig12.values.items() if k.startswith("downstream"))
    fig9 = next(c for c in rows if c.where.startswith("Fig. 9"))
    assert fig9.values["simulation_follows_eq12"] is True
