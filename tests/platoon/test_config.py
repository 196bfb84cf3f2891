"""Scenario files: validation errors name file, key, given and accepted; overrides coerce types."""
import dataclasses

import pytest

from platoon.config import (
    ConfigError,
    EventSpec,
    GuidanceConfig,
    PathSpec,
    PlatoonSpec,
    ScenarioConfig,
    SensorConfig,
    load_scenario,
    parse_overrides,
    scenario_from_dict,
    shipped_scenarios,
    with_overrides,
)

SHIPPED = ("figure8", "gps-gap", "separation", "leader-stop", "dynamic-separation", "lateral-laws")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_by_name(name):
    cfg = load_scenario(name)
    assert cfg.name == name
    assert name in shipped_scenarios()
    assert cfg.n_steps == round(cfg.duration_s / cfg.dt_s)


def _write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = """
name = "t"
duration_s = 10.0
[[platoons]]
agents = 3
path = { type = "straight" }
"""


@pytest.mark.parametrize(
    "text, key, given, accepted",
    [
        (BASE + "\n[guidance]\nfoo = 1\n", "guidance.foo", "1", "one of the keys"),
        (BASE + "\n[guidance]\nv_max_mps = -3.0\n", "guidance.v_max_mps", "-3.0", "> 0"),
        (BASE + "\n[guidance]\nlateral = \"cosine\"\n", "guidance.lateral", "cosine", "'sine'"),
        (BASE + "\n[sensors]\ngps_interval_s = 0\n", "sensors.gps_interval_s", "0", '"never"'),
        (BASE + "\n[guidance]\nseparation = \"dynamic\"\nr_d_max_m = 60.0\n",
         "guidance.r_d_max_m", "60.0", "below sensors.sensing_range_m"),
        (BASE.replace("agents = 3", "agents = \"three\""), "platoons[0].agents", "three", "integer"),
        (BASE.replace("agents = 3", "agents = 3\nv_d_mps = -1.0"), "platoons[0].v_d_mps", "-1.0", ">= 0"),
        ("bogus = 2\n" + BASE, "bogus", "2", "one of the keys"),
        (BASE.replace('type = "straight"', 'type = "straight", radius_m = 5.0'),
         "platoons[0].path.radius_m", "5.0", "for a straight path"),
        (BASE + "\n[[events]]\nt_s = 1.0\nagent = 7\n", "events[0].agent", "7", "an index < 3"),
        # seeds, sizes and times: refused up front, never a traceback after the run
        ("seed = 18446744073709551616\n" + BASE, "seed", "18446744073709551616",
         "an integer from 0 to 18446744073709551615"),
        ("seed = -1\n" + BASE, "seed", "-1", "an integer from 0"),
        (BASE.replace("duration_s = 10.0", "duration_s = 10.05"), "duration_s", "10.05",
         "a positive multiple of dt_s = 0.1"),
        (BASE.replace("duration_s = 10.0", "duration_s = 0.05"), "duration_s", "0.05",
         "a positive multiple of dt_s = 0.1"),
        (BASE + "\n[[events]]\nt_s = 10.0\nagent = 1\n", "events[0].t_s", "10.0",
         "a time < duration_s = 10"),
        (BASE + "\n[[events]]\nt_s = 25.0\nagent = 1\n", "events[0].t_s", "25.0", "never happens"),
        (BASE.replace("agents = 3", "agents = 3\naltitude_m = -100.0"), "platoons[0].altitude_m",
         "-100.0", ">= 0"),
    ],
)
def test_validation_errors_name_file_key_given_accepted(tmp_path, text, key, given, accepted):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert msg.startswith("bad.toml")
    assert repr(key) in msg
    assert given in msg
    assert accepted in msg
    assert isinstance(info.value, ValueError)


def test_unknown_scenario_and_bad_toml(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario 'nope'.*figure8"):
        load_scenario("nope")
    with pytest.raises(ValueError, match="bad.toml: not valid TOML"):
        load_scenario(_write(tmp_path, "x = = 1"))


def test_overrides_coerce_types_and_name_set():
    cfg = load_scenario("leader-stop", {"guidance.velocity": "downstream", "limits.accel_mps2": "3",
                                        "platoons.agents": "4", "sensors.gps_interval_s": "never",
                                        "estimator.process_noise": "false"})
    assert cfg.guidance.velocity == "downstream"
    assert cfg.limits.accel_mps2 == 3.0 and isinstance(cfg.limits.accel_mps2, float)
    assert cfg.platoons[0].agents == 4
    assert cfg.sensors.gps_interval_s is None
    assert cfg.estimator.process_noise is False
    with pytest.raises(ConfigError, match=r"\(--set guidance.k_target\).*'guidance.k_target'.*'x'"):
        load_scenario("figure8", {"guidance.k_target": "x"})


def test_parse_overrides():
    assert parse_overrides(["a.b=1", "c=upstream", "d=[1, 2]", "e=2.5", "f=true"]) == {
        "a.b": 1, "c": "upstream", "d": [1, 2], "e": 2.5, "f": True}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_overrides(["novalue"])


def test_programmatic_constructor_validates_and_round_trips():
    cfg = ScenarioConfig(platoons=(PlatoonSpec(agents=3, path=PathSpec("circle", radius_m=80.0)),),
                         guidance=GuidanceConfig(velocity="upstream"),
                         sensors=SensorConfig(gps_interval_s=None),
                         events=(EventSpec(t_s=2.0, agent=1),), duration_s=5.0)
    import tomllib

    again = scenario_from_dict(tomllib.loads(cfg.to_toml()))
    assert again == cfg
    with pytest.raises(ConfigError, match="'agents'"):
        PlatoonSpec(agents=0)
    with pytest.raises(ConfigError, match="estimator.update_interval_s"):
        ScenarioConfig(dt_s=0.3)
    changed = with_overrides(cfg, {"platoons.0.agents": 2})
    assert changed.platoons[0].agents == 2 and changed.guidance == cfg.guidance
    assert dataclasses.replace(cfg, duration_s=7.0).duration_s == 7.0


def test_airspace_table_without_known_type_is_a_clear_error(tmp_path):
    path = _write(tmp_path, 'name = "a"\n[airspace]\ntype = "teleport"\n')
    with pytest.raises(ValueError) as info:
        load_scenario(path)
    assert "bad.toml" in str(info.value)


def test_largest_seed_and_a_duration_of_whole_steps_are_accepted(tmp_path):
    cfg = load_scenario(_write(tmp_path, "seed = 18446744073709551615\n" + BASE.replace(
        "duration_s = 10.0", "duration_s = 0.3")))
    assert cfg.seed == 2**64 - 1 and cfg.n_steps == 3  # 0.3 / 0.1 is 2.9999999999999996
    with pytest.raises(ConfigError, match="platoons.0.altitude_m|altitude_m"):
        with_overrides(cfg, {"platoons.0.altitude_m": -1.0})


@pytest.mark.parametrize("make, args", [
    (lambda d: None, ("nope",)),
    (lambda d: (d / "bad.toml").write_text("name = [unclosed"), ("bad.toml",)),
    (lambda d: (d / "bin.toml").write_bytes(b"\xff\xfe\x00garbage"), ("bin.toml",)),
    (lambda d: (d / "dir.toml").mkdir(), ("dir.toml",)),
])
def test_every_configuration_mistake_is_a_config_error(tmp_path, make, args):
    """One error type for configuration: file, syntax and key mistakes alike."""
    from platoon.config import ConfigError, load_scenario

    make(tmp_path)
    target = args[0] if args[0] == "nope" else str(tmp_path / args[0])
    with pytest.raises(ConfigError):
        load_scenario(target)


def test_malformed_set_is_a_config_error():
    from platoon.config import ConfigError, parse_overrides

    for bad in ("novalue", "=3"):
        with pytest.raises(ConfigError, match="KEY=VALUE"):
            parse_overrides([bad])
