"""A run that needs more memory than the machine has is refused before any work."""
import pytest

from platoon import memory
from platoon.config import load_scenario
from platoon.memory import InsufficientMemoryError, check_memory, estimate_memory


def test_estimate_follows_the_size_of_the_covariance():
    one = estimate_memory(load_scenario("figure8", {"platoons.agents": 100}))
    two = estimate_memory(load_scenario("figure8", {"platoons.agents": 200}))
    assert one.filters == 1 and one.states == 400 and two.states == 800
    assert two.estimator == 4 * one.estimator  # P is (B, 4n, 4n)
    assert one.estimator == memory.ESTIMATOR_COPIES * 400 * 400 * 8
    per_platoon = estimate_memory(load_scenario("layers"))
    fleet = estimate_memory(load_scenario("layers", {"estimator.scope": "fleet"}))
    assert per_platoon.filters == 12 and fleet.filters == 1
    assert fleet.estimator == 12 * per_platoon.estimator  # one filter of 12x the states
    short = estimate_memory(load_scenario("figure8", {"duration_s": 60.0}))
    long = estimate_memory(load_scenario("figure8", {"duration_s": 600.0}))
    assert long.recording * 601 == short.recording * 6001  # (T + 1) steps recorded


def test_refused_with_the_estimate_and_the_way_out(monkeypatch):
    config = load_scenario("figure8")
    need = estimate_memory(config).total
    monkeypatch.setattr(memory, "available_memory", lambda: need + 1)
    assert check_memory(config).total == need
    monkeypatch.setattr(memory, "available_memory", lambda: need - 1)
    with pytest.raises(InsufficientMemoryError, match="shorter duration_s") as err:
        check_memory(config)
    assert "is available" in str(err.value) and "\n" not in str(err.value)
    monkeypatch.setattr(memory, "available_memory", lambda: 2 * need - 1)
    assert check_memory(config).total == need
    with pytest.raises(InsufficientMemoryError, match="x 2 runs at once.*fewer --workers"):
        check_memory(config, parallel=2)  # a sweep's two local workers
    monkeypatch.setattr(memory, "available_memory", lambda: None)  # unknown: no refusal
    assert check_memory(config).total == need


def test_ten_thousand_agents_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import platoon.simulate
    from platoon.cli import main

    monkeypatch.setattr(platoon.simulate, "simulate", lambda *a, **k: pytest.fail("simulated"))
    monkeypatch.setattr(memory, "available_memory", lambda: 24 * 10**9)  # the machine of the report
    out = tmp_path / "big"
    assert main(["simulate", "figure8", "--set", "platoons.agents=10000", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    # 10,000 agents stream their records (recording.stream = "auto"): one chunk in memory.
    need = estimate_memory(load_scenario("figure8", {"platoons.agents": 10000})).total
    assert err.startswith(f"platoon: error: figure8.toml: this run needs about {need / 1e9:.1f} GB")
    assert "40000 states" in err and "fewer agents per filter" in err and "\n" not in err
    assert not out.exists()
    # and on this machine, whatever it has (no monkeypatch): refused, never killed
    monkeypatch.undo()
    monkeypatch.setattr(platoon.simulate, "simulate", lambda *a, **k: pytest.fail("simulated"))
    assert main(["simulate", "figure8", "--set", "platoons.agents=10000", "--out", str(out)]) == 2
    assert "this run needs about" in capsys.readouterr().err


def test_available_memory_is_positive_here():
    avail = memory.available_memory()
    assert avail is None or avail > 0
