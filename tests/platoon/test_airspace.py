"""Airspace geometry, platoon assignment and vectorized conformance (SPEC section 7)."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon import airspace as A
from platoon.config import ConfigError, LayersSpec, load_scenario, parse_airspace


def _angle_diff(a, b):
    return np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))


def test_compass_bearing_matches_the_direction_vector(rng):
    psi = rng.uniform(-np.pi, np.pi, 200)
    # Independent oracle: a compass bearing is atan2(east, north) of the direction of flight.
    oracle = np.arctan2(np.cos(psi), np.sin(psi))
    assert_allclose(_angle_diff(A.compass_bearing(psi), oracle), 0.0, rtol=0, atol=1e-12)
    assert_allclose(_angle_diff(A.heading_from_bearing(A.compass_bearing(psi)), psi), 0.0,
                    rtol=0, atol=1e-12)
    assert_allclose(np.degrees(A.compass_bearing([0.0, np.pi / 2])), [90.0, 0.0], rtol=0, atol=1e-12)


def test_default_layers_follow_the_paper_table():
    air = parse_airspace({"type": "layers"}).structure
    assert [l.name for l in air.layers] == list(A.LAYER_NAMES)
    assert_allclose([l.altitude_m for l in air.layers], 150.0 + 150.0 * np.arange(8), rtol=0, atol=1e-9)
    north = air.layers[0]
    # Fig. 3A: North is -22.5..22.5 deg of bearing, i.e. psi in 67.5..112.5 deg.
    assert north.admits(np.radians([67.6, 90.0, 112.4])).all()
    assert not north.admits(np.radians([67.4, 112.6, -90.0, 0.0])).any()
    south = air.layers[4]  # 157.5..202.5 deg, across the +-180 wrap
    assert south.admits(np.radians([-90.0, -67.6, -112.4])).all()


def test_default_layers_partition_the_headings(rng):
    air = parse_airspace({"type": "layers"}).structure
    psi = rng.uniform(-np.pi, np.pi, 5000)
    count = sum(l.admits(psi).astype(int) for l in air.layers)
    assert (count == 1).all()


@pytest.mark.parametrize("table, key, match", [
    ({"base_altitude_m": 100.0}, "airspace.base_altitude_m", "150 to 1220 m"),
    ({"spacing_m": 200.0}, "airspace.spacing_m", "top layer would be at 1550 m"),
    ({"altitudes_m": [150.0, 200.0], "bearings_deg": [0.0, 90.0]}, "airspace.altitudes_m",
     "at least spacing_m = 150 m apart"),
    ({"range_width_deg": 0.0}, "airspace.range_width_deg", "> 0 and <= 360"),
    ({"names": ["a"]}, "airspace.names", "a list of 8 strings"),
    ({"colour": "red"}, "airspace.colour", "one of the keys"),
    ({"highlight": 12}, "airspace.highlight", "0..11"),
    ({"agents": [8, 0]}, "airspace.agents", "integers >= 1"),
    ({"platoon": {"leader": "teleport"}}, "airspace.platoon.leader", "'target'"),
])
def test_layers_table_errors(table, key, match):
    with pytest.raises(ConfigError, match=match) as info:
        parse_airspace({"type": "layers", **table}, where="f.toml")
    assert info.value.key == key and info.value.where == "f.toml"


def test_airspace_spec_is_built_once_and_frozen():
    spec = parse_airspace({"type": "layers", "platoons": 3, "agents": [4, 5]})
    assert isinstance(spec, LayersSpec) and spec.agents == (4, 5)
    assert [p.agents for p in spec.platoon_specs] == [4, 5, 4]
    assert spec.structure is spec.structure and len(spec.assignments) == 3
    with pytest.raises(AttributeError):
        spec.platoons = 4
    # The same table gives an equal spec (the file form is the identity).
    assert parse_airspace({"type": "layers", "platoons": 3, "agents": [4, 5]}) == spec


def _sample_states(spec, n=400):
    """Points, headings and altitudes along every assigned path (the ideal flight)."""
    xs, owner = [], []
    for a, platoon in zip(spec.assignments, spec.platoon_specs):
        path = platoon.path.build()
        s0 = platoon.start_s_m or 0.0
        span = path.length if math.isfinite(path.length) and path.length < 1e5 else 18000.0
        s = s0 + np.linspace(0.0, span, n)
        if not getattr(path, "closed", False):
            s = np.clip(s, 0.0, path.length)
        p = path.point(s)
        x = np.column_stack([p, np.full(n, a.altitude_m), path.heading(s)])
        xs.append(x)
        owner.append(np.full(n, a.platoon))
    return np.concatenate(xs), np.concatenate(owner)


@pytest.mark.parametrize("kind", ["layers", "zones"])
def test_assigned_paths_conform(kind):
    spec = parse_airspace({"type": kind})
    zones = spec.zone_arrays()
    x, owner = _sample_states(spec)
    res = A.conformance(x, zones, owner)
    for name, (bad, value) in res.items():
        assert not bad.any(), (name, np.flatnonzero(bad)[:5])
        assert_allclose(value, 0.0, rtol=0, atol=0)


def test_layer_assignment_geometry():
    spec = parse_airspace({"type": "layers", "platoons": 12})
    air, assignments = spec.structure, spec.assignments
    assert [a.agents for a in assignments] == [8, 9, 10] * 4
    for a in assignments:
        layer = air.layers[a.zone]
        assert a.zone == a.platoon % 8
        assert layer.admits(a.path[1]["heading"])
        assert_allclose(_angle_diff(a.path[1]["heading"], layer.heading_rad), 0, rtol=0, atol=1e-12)
        assert a.altitude_m == layer.altitude_m
    # Two platoons share the N layer: parallel lanes lane_spacing_m apart.
    p0 = spec.platoon_specs[0].path.build()
    p8 = spec.platoon_specs[8].path.build()
    _, e = p0.project(p8.point(np.array([0.0, 5000.0, 17000.0])))
    assert_allclose(np.abs(e), air.lane_spacing_m, rtol=1e-12, atol=1e-9)


def test_zones_alternate_and_ring_start_angle():
    air = parse_airspace({"type": "zones"}).structure
    assert [r.clockwise for r in air.rings] == [False, True, False]
    assert [r.inbound for r in air.radials] == [False, True] * 4
    zones = parse_airspace({"type": "zones"})
    assert sum(a.kind == "ring" for a in zones.assignments) == 8
    for a, platoon in zip(zones.assignments, zones.platoon_specs):
        spec, start = platoon.path, platoon.start_s_m
        path = spec.build()
        par = a.path[1]
        if a.kind == "ring":
            expected = np.array(par["center"]) + par["radius"] * np.array(
                [math.cos(par["phase"]), math.sin(par["phase"])])
            assert_allclose(path.point(np.array([start]))[0], expected, rtol=1e-12, atol=1e-6)
        else:
            rad = air.radials[a.zone]
            r0 = np.hypot(*spec.start_m)
            assert_allclose(r0, rad.r_outer_m if rad.inbound else rad.r_inner_m, rtol=1e-12, atol=1e-6)


@pytest.mark.parametrize("table, key, match", [
    ({"ring_radii_m": [1000.0, 1100.0]}, "airspace.ring_radii_m", "overlap"),
    ({"radial_altitude_m": 350.0}, "airspace.radial_altitude_m", "at least 150 m"),
    ({"radial_inner_m": 500.0, "radial_outer_m": 400.0}, "airspace.radial_outer_m", "> 500"),
    ({"ring_altitudes_m": [300.0]}, "airspace.ring_altitudes_m", "a list of 3 values"),
    ({"first_ring_clockwise": 1}, "airspace.first_ring_clockwise", "true or false"),
    ({"type": "tubes"}, "airspace.type", "'layers' or 'zones'"),
])
def test_zones_table_errors(table, key, match):
    with pytest.raises(ConfigError, match=match) as info:
        parse_airspace({"type": "zones", **table}, where="f.toml")
    assert info.value.key == key


def test_conformance_detects_each_violation():
    spec = parse_airspace({"type": "zones", "platoons": 12})
    assignments = spec.assignments
    zones = spec.zone_arrays()
    x, owner = _sample_states(spec, n=50)
    ring = np.isin(owner, [a.platoon for a in assignments if a.kind == "ring"])
    # Wrong way: heading reversed.
    bad = x.copy()
    bad[:, 3] += np.pi
    wrong, value = A.conformance(bad, zones, owner)["wrong_way"]
    assert wrong.all()
    assert_allclose(value, np.pi, rtol=0, atol=1e-9)
    # Leaving the zone: 200 m outwards from the centre line of a 300 m wide ring.
    out = x.copy()
    r = np.hypot(out[:, 0], out[:, 1])
    out[ring, :2] *= ((r[ring] + 200.0) / r[ring])[:, None]
    left, value = A.conformance(out, zones, owner)["outside_zone"]
    assert left[ring].all()
    assert_allclose(value[ring], 200.0 - 150.0, rtol=1e-9, atol=1e-6)
    # Altitude.
    up = x.copy()
    up[:, 2] += 60.0
    high, value = A.conformance(up, zones, owner)["altitude"]
    assert high.all()
    assert_allclose(value, 60.0, rtol=1e-12, atol=1e-9)


def test_layer_heading_violation_value():
    spec = parse_airspace({"type": "layers", "platoons": 8})
    zones = spec.zone_arrays()
    x, owner = _sample_states(spec, n=20)
    turned = x.copy()
    turned[:, 3] += np.radians(40.0)  # 40 deg off the middle of a 45 deg range: 17.5 deg out
    bad, value = A.conformance(turned, zones, owner)["heading"]
    assert bad.all()
    assert_allclose(np.degrees(value), 17.5, rtol=1e-9, atol=1e-9)


def test_fleet_scenarios_load():
    for name, first in (("layers", "P0 N"), ("zones", "P0 ring 0 (ccw)")):
        cfg = load_scenario(name)
        assert cfg.n_platoons == 12
        assert [p.agents for p in cfg.platoons] == [8, 9, 10] * 4
        assert cfg.sensors.sensing_range_m == 105.0
        assert cfg.sensors.gps_interval_s == 30.0
        assert cfg.platoons[0].name == first
    cfg = load_scenario("layers", overrides={"airspace.agents": [4], "airspace.platoons": 3})
    assert [p.agents for p in cfg.platoons] == [4, 4, 4]
    with pytest.raises(ConfigError, match=r"layers.toml \(--set airspace.highlight\)"):
        load_scenario("layers", overrides={"airspace.highlight": 12})
    with pytest.raises(ConfigError, match="platoon.bogus"):
        load_scenario("layers", overrides={"airspace.platoon.bogus": 1})
    # monitors and plots read the spec parsed here; nothing parses the table again.
    assert cfg.airspace.platoon_specs == cfg.platoons


def test_geometry_does_not_know_the_file_format():
    # platoon.config imports the geometry; the geometry imports nothing of platoon (no cycle,
    # hidden or not), and the [airspace] keys are parsed in platoon.config only.
    import ast
    import pathlib

    src = pathlib.Path(A.__file__).read_text()
    mods = [n.module for n in ast.walk(ast.parse(src)) if isinstance(n, ast.ImportFrom)]
    mods += [a.name for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Import) for a in n.names]
    assert [m for m in mods if m and m.startswith("platoon")] == []
    assert "_deg" not in src.replace("np.degrees", "")


def test_scenario_holds_the_parsed_spec_and_nothing_parses_it_again(monkeypatch):
    import dataclasses

    import platoon.config as C
    from platoon.monitors import ConformanceMonitor, monitors_for

    cfg = load_scenario("zones")
    assert isinstance(cfg.airspace, C.ZonesSpec)

    def no_parse(*args, **kwargs):
        raise AssertionError("the [airspace] table was parsed again")

    monkeypatch.setattr(C, "parse_airspace", no_parse)
    sep, conf = monitors_for(cfg)
    assert isinstance(conf, ConformanceMonitor)
    assert conf.zones.names == cfg.airspace.zone_arrays().names
    # The spec and the platoons belong together: replacing one alone is refused.
    with pytest.raises(ConfigError, match="platoons of the airspace"):
        dataclasses.replace(cfg, platoons=cfg.platoons[:2])
    assert dataclasses.replace(cfg, platoons=cfg.platoons[:2], airspace=None).n_platoons == 2
    with pytest.raises(ConfigError, match="AirspaceSpec"):
        dataclasses.replace(cfg, airspace={"type": "zones"})
