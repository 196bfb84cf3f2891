"""The fleet section of ``platoon reproduce`` (quick mode) and its figures."""
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.claims import fleet as F
from platoon.reproduce import VERDICTS


@pytest.fixture(scope="module")
def quick_section(tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet")
    return out, F.section(out, quick=True)


@pytest.mark.slow
def test_section_claims_and_figures(quick_section):
    out, claims = quick_section
    assert len(claims) == 3
    for c in claims:
        assert c.verdict in VERDICTS and c.verdict != "error"
        assert (out / c.figure).is_file()
    for name in ("fleet_layers.png", "fleet_zones.png", "fig15_layers_rmse.png", "fig17_zones_rmse.png"):
        assert (out / name).stat().st_size > 10_000
    layers = claims[0]
    summary = json.loads((out / "fleet_layers_summary.json").read_text())
    mine = sorted((a for a in summary["agents"] if a["platoon"] == layers.values["highlight"]),
                  key=lambda a: a["index"])
    assert_allclose(layers.values["rmse_x_m"], [a["rmse_x_m"] for a in mine], rtol=1e-12, atol=0)
    assert_allclose(layers.values["rmse_y_m"], [a["rmse_y_m"] for a in mine], rtol=1e-12, atol=0)
    below = (np.array(layers.values["rmse_x_m"]) < 2) & (np.array(layers.values["rmse_y_m"]) < 2)
    assert (layers.verdict == "reproduced") == bool(below.all())
    assert summary["wall_time_s"] > 0 and "separation" in summary


def test_verdict_rule():
    assert F._verdict([1.0, 1.5], [1.9, 0.2], 2.0) == "reproduced"
    assert F._verdict([1.0, 2.5], [1.0, 1.0], 2.0) == "partly reproduced"
    assert F._verdict([3.0, 2.5], [1.0, 1.0], 2.0) == "not reproduced"


def test_verdict_over_seeds_pools_agents_and_seeds():
    assert F._verdict_seeds({1: (1.0, 1.5, 8), 2: (1.2, 1.9, 8)}, 8) == "reproduced"
    assert F._verdict_seeds({1: (2.6, 2.2, 3), 2: (2.1, 1.6, 7), 3: (1.6, 2.2, 7)}, 8) == "partly reproduced"
    assert F._verdict_seeds({1: (3.0, 3.0, 1), 2: (3.0, 3.0, 2)}, 8) == "not reproduced"
