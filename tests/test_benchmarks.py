"""benchmarks/: the harness's arithmetic (on a fake clock) and that run_all.py runs every script.

Nothing here times anything: the harness is driven by a fake ``perf_counter`` whose readings
the timed callables set, and ``run_all.py --tiny`` only has to run and print its table.
"""
import inspect
import json
import sys
import time
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import harness  # noqa: E402
import run_all  # noqa: E402


class FakeClock:
    """``perf_counter`` replacement: the timed callables advance it by known amounts."""

    def __init__(self):
        self.now = 0.0
        self.calls = []

    def __call__(self):
        return self.now

    def advance(self, label, dt):
        def fn(*args):
            self.calls.append(label)
            self.now += dt
        return fn


@pytest.fixture
def clock(monkeypatch):
    c = FakeClock()
    monkeypatch.setattr(harness.time, "perf_counter", c)
    monkeypatch.setattr(harness, "SETTLE_S", 0.0)
    return c


def test_settle_busy_waits_on_the_monotonic_clock(monkeypatch):
    # its own clock: the fake perf_counter of the other tests never advances by itself
    monkeypatch.setattr(harness.time, "perf_counter", lambda: 0.0)
    t = time.monotonic()
    harness.settle(0.05)
    assert time.monotonic() - t >= 0.05
    t = time.monotonic()
    harness.settle(0.0)
    assert time.monotonic() - t < 0.05


def test_compare_interleaves_and_takes_the_median_ratio(clock):
    steps = iter([1.0, 2.0, 1.0, 4.0, 1.0])  # toolkit times per call: median 1, max 4
    state = {"dt": 1.0}

    def toolkit():
        state["dt"] = next(steps, 1.0)
        clock.now += state["dt"]
        clock.calls.append("t")

    res = harness.compare("x", toolkit, clock.advance("r", 10.0), target=5.0, repeats=4, warmup=1)
    assert clock.calls == ["t", "r"] * 5  # one warm-up round, then 4 timed, interleaved
    # timed toolkit times 2, 1, 4, 1 -> per-round ratios 5, 10, 2.5, 10
    assert res.medians["toolkit"] == pytest.approx(1.5, rel=1e-12, abs=0)
    assert res.spreads["toolkit"] == pytest.approx((1.0, 4.0), rel=1e-12, abs=0)
    assert res.medians["reference"] == pytest.approx(10.0, rel=1e-12, abs=0)
    assert res.value == pytest.approx(7.5, rel=1e-12, abs=0)
    assert res.spread == pytest.approx((2.5, 10.0), rel=1e-12, abs=0)
    assert res.passed is True and res.repeats == 4
    assert "7.50x" in res.line() and "target >= 5.00x: met" in res.line()


def test_compare_slowdown_work_setup_and_no_target(clock):
    built = []
    res = harness.compare("y", clock.advance("t", 3.0), clock.advance("r", 2.0), target=1.4,
                          sense="<=", ratio="toolkit/reference", work=(1.0, 2.0), repeats=5,
                          warmup=0, setup_toolkit=lambda: built.append(1))
    assert len(built) == 5  # setup before every (untimed) call
    assert res.value == pytest.approx(3.0, rel=1e-12, abs=0)  # 3 s / (2 s / 2 units)
    assert res.passed is False
    info = harness.compare("z", clock.advance("t", 1.0), clock.advance("r", 2.0), target=None)
    assert info.passed is None and "informational" in info.line()
    tp = harness.throughput("tp", info, "toolkit", 100.0, target=50.0, unit="points/s")
    assert tp.value == pytest.approx(100.0, rel=1e-12, abs=0) and tp.passed is True
    assert json.loads(json.dumps(tp.to_dict()))["passed"] is True


@pytest.mark.parametrize("kw", [dict(repeats=0), dict(warmup=-1), dict(sense=">"),
                                dict(ratio="a/b"), dict(work=(1.0, 0.0))])
def test_compare_rejects_bad_arguments(kw):
    with pytest.raises(ValueError):
        harness.compare("bad", lambda: None, lambda: None, **{"target": 1.0, **kw})


def test_environment_names_what_timings_depend_on():
    env = harness.environment()
    assert {"python", "numpy", "casadi", "cpu_count", "loadavg", "blas",
            "toolkit_threads"} <= set(env)
    text = harness.format_environment(env)
    assert "load average" in text and "toolkit thread pool" in text


def test_run_all_tiny_runs_every_script_and_prints_the_table(capsys):
    assert run_all.main(["--tiny"]) == 0
    out = capsys.readouterr().out
    table = out[out.index("script "):]
    for name in run_all.SCRIPTS:
        assert f"\n{name} " in table, name
    assert "ERROR" not in table and "agreement FAIL" not in table
    assert "target" in table and "status" in table
    import bench_ekf

    if bench_ekf.has_consistency_keywords():  # the consistent default against the original step
        assert "default (consistent) / original" in table


def test_run_all_json(capsys):
    assert run_all.main(["--tiny", "--only", "simulate", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    (res, *_) = data["scripts"]["simulate"]["results"]
    assert data["scripts"]["simulate"]["error"] is None
    assert {"name", "target", "value", "spread", "medians", "passed"} <= set(res)


def test_bench_ekf_uses_the_consistency_keywords_when_the_filter_takes_them(monkeypatch):
    import bench_ekf

    from platoon.ekf import CentralizedEKF, DenseEKF

    seen = []

    def keyworded(cls):
        class Filter(cls):
            def __init__(self, x0, P0, *, kind="oc-ekf", prediction="exact",
                         gate_probability=0.999, **kw):
                if gate_probability not in ("off", 0.999):
                    raise ValueError(f"bad gate_probability {gate_probability!r}")
                seen.append((cls.__name__, kind, prediction, gate_probability))
                given = dict(kind=kind, prediction=prediction, gate_probability=gate_probability)
                # forward them where the real filter takes them (once the consistency change is in)
                super().__init__(x0, P0, **kw, **{k: v for k, v in given.items() if k in real})
        real = set(inspect.signature(cls).parameters)
        return Filter
        return Filter

    monkeypatch.setattr(bench_ekf, "CentralizedEKF", keyworded(CentralizedEKF))
    monkeypatch.setattr(bench_ekf, "DenseEKF", keyworded(DenseEKF))
    args = harness.parse(harness.make_parser("t", bench_ekf.add_args),
                         ["--sizes", "3", "--repeats", "1", "--warmup", "0"])
    results, ok = bench_ekf.run(args, log=lambda *a: None)
    assert ok
    (slow,) = [r for r in results if "default (consistent) / original" in r.name]
    assert slow.sense == "<=" and slow.target == 1.5 and "gate_probability=off" in slow.name
    # the agreement check and the 'original' side ran the Euler EKF without gating
    assert ("CentralizedEKF", "ekf", "euler", "off") in seen
    assert ("DenseEKF", "ekf", "euler", "off") in seen
    # the timed toolkit side against filterpy ran the defaults
    assert ("CentralizedEKF", "oc-ekf", "exact", 0.999) in seen



def test_run_all_markdown_names_each_command(capsys):
    assert run_all.main(["--tiny", "--only", "simulate", "--markdown"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| `python benchmarks/")]
    assert rows and all("bench_simulate.py" in r and r.count("|") == 7 for r in rows)


@pytest.mark.parametrize("name", ["motion", "radar", "motion_exact", "se2_retract"])
def test_bench_generated_reference_has_the_models_jacobian_inputs(name, rng):
    # The SymPy reference of bench_generated.py differentiates with respect to the inputs the
    # generated <name>_jacobian has (MODELS[name].jacobian_inputs()): x and u for motion_exact,
    # d for se2_retract; values and Jacobians equal the generated functions.
    import bench_generated
    import numpy as np
    from numpy.testing import assert_allclose

    from analysis.models import MODELS
    from platoon.loader import load_functions

    fns = load_functions()
    n = 6
    args = [rng.uniform(0.1, 1.0, (n, k)) if k == 1 else rng.normal(0.0, 1.0, (n, k))
            for _, k in MODELS[name].inputs]
    ref = bench_generated._lambdified(name)(*args)
    value = fns[name](*args)[0]
    jacobians = list(fns[name + "_jacobian"](*args))
    assert len(ref) == 1 + len(MODELS[name].jacobian_inputs()) == 1 + len(jacobians)
    for a, b in zip(ref, [value] + jacobians):
        assert_allclose(np.reshape(a, b.shape), b, rtol=1e-9, atol=1e-10)


def test_bench_scale_memory_growth_from_the_trace():
    import bench_scale

    gib = 2**30
    # Flat after the first tenth: no growth; a steady climb of 1 GiB over 10 minutes.
    flat = [gib // 2] + [gib] * 599
    assert bench_scale.memory_growth(flat, 600.0) == (1.0, 1.0, 0.0)
    climb = [gib + i * gib // 600 for i in range(600)]
    a, b, slope = bench_scale.memory_growth(climb, 600.0)
    assert abs(slope - (b - a) / ((600 - 1 - 59) / 60.0)) < 1e-12 and 0.095 < slope < 0.105
    assert all(v != v for v in bench_scale.memory_growth([gib], 1.0))


def test_a_bad_argument_is_one_line_and_exit_2(capsys):
    def run(args, log):
        raise ValueError("--n must be >= 1, got 0\nsecond line")

    assert harness.main_for("x", lambda ap: None, run, ["--repeats", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [err[0]] and err[0].endswith("error: --n must be >= 1, got 0")


def test_check_sharded_compares_summaries_and_runs_both(capsys):
    import check_sharded

    a = {"n_agents": 3, "x": [1.0, 2.0], "wall_time_s": 1.0, "recording": {"chunks": 1, "samples": 3}}
    b = {"n_agents": 3, "x": [1.0, 2.0 * (1 + 1e-12)], "wall_time_s": 9.0, "sharding": {},
         "recording": {"chunks": [1, 1], "samples": 3}}
    diffs, worst = check_sharded.compare_summaries(a, b)
    assert diffs == [] and 0 < worst < 2e-12
    diffs, _ = check_sharded.compare_summaries(a, dict(b, n_agents=4, extra=1))
    assert diffs == ["/extra: only in the sharded run", "/n_agents: 3 against 4"]
    assert check_sharded.main(["--platoons", "30", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "0 entries differ" in out and "agree to 1e-09: yes" in out
    with pytest.raises(SystemExit) as exc:
        check_sharded.main(["--platoons", "100000000"])
    assert exc.value.code == 2
