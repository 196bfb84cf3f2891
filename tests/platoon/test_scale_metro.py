"""The metro scenario: its layout keeps Lowry's separation, its sizes and refusals."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from platoon.config import ConfigError, load_scenario
from platoon.paths import Straight
from platoon.simulate import initial_states


def test_metro_paths_stay_in_the_area_and_away_from_the_zones_tiles():
    cfg = load_scenario("metro", {"airspace.platoons": 3000})
    metro = cfg.airspace.structure
    w = metro.area_m / metro.tiles
    zc = metro.tile_centers()[list(metro.zone_tiles)]
    s = np.linspace(0.0, metro.path_length_m, 181)  # every 100 m: an oracle apart from the clipping
    layer = [a.kind == "layer" for a in cfg.airspace.assignments]
    assert sum(layer) == 3000 - 48  # 24 platoons in each of the two zones tiles
    for spec, is_layer in zip(cfg.platoons, layer):
        if not is_layer:
            continue
        path = spec.path.build()
        assert isinstance(path, Straight)
        p = path.point(s)
        assert (np.abs(p) <= 0.5 * metro.area_m + 1e-6).all()
        for c in zc:
            assert not (np.abs(p - c) < 0.5 * w + metro.margin_m - 1e-6).all(axis=1).any()


def test_metro_nominal_traffic_keeps_lowry_separation():
    cfg = load_scenario("metro", {"airspace.platoons": 4000})
    x, active, _ = initial_states(cfg)
    p = x[active]
    platoon = np.nonzero(active)[0]
    pairs = cKDTree(p[:, :2]).query_pairs(50.0, output_type="ndarray")
    other = platoon[pairs[:, 0]] != platoon[pairs[:, 1]]
    close = np.abs(p[pairs[:, 0], 2] - p[pairs[:, 1], 2]) < 150.0
    assert not (other & close).any()
    # Within a layer every platoon flies the same heading at the same speed: the start is the
    # nominal separation for the whole flight. Layers are 150 m apart in altitude.
    layers = {round(a.altitude_m) for a in cfg.airspace.assignments if a.kind == "layer"}
    assert sorted(layers) == [150 * k for k in range(1, 9)]
    assert cfg.n_agents == sum(s.agents for s in cfg.platoons) and cfg.n_agents > 30000


@pytest.mark.parametrize("platoons, message", [(0, "an integer >= 1"), (-3, "an integer >= 1"),
                                               (10**6, "at most about")])
def test_metro_platoon_count_refused(platoons, message):
    with pytest.raises(ConfigError, match=message):
        load_scenario("metro", {"airspace.platoons": platoons})


def test_metro_full_size_loads():
    cfg = load_scenario("metro", {"airspace.platoons": 125000})
    assert cfg.n_platoons == 125000 and cfg.n_agents >= 10**6
    assert cfg.recording_every == 10 and cfg.monitor_every == 10 and cfg.streamed
