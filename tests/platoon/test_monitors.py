"""Separation and conformance monitors: intervals, and agreement with a dense reference."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon import airspace as A
from platoon.config import parse_airspace
from platoon.monitors import ConformanceMonitor, IntervalTracker, SeparationMonitor


def test_interval_tracker_merges_consecutive_steps():
    tr = IntervalTracker("min")
    seq = [["a"], ["a", "b"], ["a"], [], ["a"]]
    vals = {"a": [5.0, 3.0, 4.0, None, 9.0], "b": [None, 7.0, None, None, None]}
    for t, keys in enumerate(seq):
        tr.update(float(t), keys, [vals[k][t] for k in keys])
    rows = tr.intervals()
    assert [(k, s, e) for k, s, e, _ in rows] == [("a", 0.0, 2.0), ("b", 1.0, 1.0), ("a", 4.0, 4.0)]
    assert_allclose([v for *_, v in rows], [3.0, 7.0, 9.0], rtol=0, atol=0)
    with pytest.raises(ValueError, match="mode"):
        IntervalTracker("mean")


def _dense_losses(x, active, lateral, vertical):
    """All-pairs reference: the set of ((platoon, i), (platoon, j)) pairs in loss."""
    B, n, _ = x.shape
    out = {}
    slots = [(b, i) for b in range(B) for i in range(n) if active[b, i]]
    for a in range(len(slots)):
        for c in range(a + 1, len(slots)):
            (b1, i1), (b2, i2) = slots[a], slots[c]
            if b1 == b2:
                continue
            d = x[b1, i1] - x[b2, i2]
            lat = np.hypot(d[0], d[1])
            if lat < lateral and abs(d[2]) < vertical:
                out[tuple(sorted([(b1, i1), (b2, i2)]))] = lat
    return out


def test_separation_monitor_matches_dense_reference(rng):
    B, n, steps = 6, 5, 12
    mon = SeparationMonitor(50.0, 150.0)
    active = np.ones((B, n), bool)
    active[2, 3:] = False
    x = np.zeros((B, n, 4))
    x[..., :2] = rng.uniform(0, 250, (B, n, 2))
    x[..., 2] = rng.choice([100.0, 200.0, 250.0, 400.0], B)[:, None]
    reference = []  # per step, the set of pairs in loss
    for k in range(steps):
        x[..., :2] += rng.normal(0, 15.0, (B, n, 2))
        mon.step(float(k), x, active)
        reference.append(_dense_losses(x, active, 50.0, 150.0))
    # Intervals of the reference, merged the same way but independently.
    expected = []
    keys = set().union(*reference)
    for key in keys:
        k = 0
        while k < steps:
            if key in reference[k]:
                start, worst = k, reference[k][key]
                while k + 1 < steps and key in reference[k + 1]:
                    k += 1
                    worst = min(worst, reference[k][key])
                expected.append((key, float(start), float(k), worst))
            k += 1
    got = [(tuple(tuple(a) for a in (e["agent_a"], e["agent_b"])), e["start_s"], e["end_s"],
            e["min_lateral_m"]) for e in mon.report()["events"]]
    assert len(expected) > 3, "the random set-up should produce some losses"
    assert sorted(g[:3] for g in got) == sorted(e[:3] for e in expected)
    assert_allclose([g[3] for g in sorted(got)], [e[3] for e in sorted(expected)], rtol=1e-12, atol=1e-9)
    assert mon.report()["losses"] == len(expected)
    # Inactive slots are never reported.
    assert all((2, i) not in (tuple(e["agent_a"]), tuple(e["agent_b"]))
               for e in mon.report()["events"] for i in (3, 4))


def test_separation_boundaries_and_same_platoon():
    x = np.zeros((3, 1, 4))
    x[1, 0, :3] = [49.0, 0.0, 150.0]     # vertical exactly 150 m: separated
    x[2, 0, :3] = [0.0, 50.0, 0.0]       # lateral exactly 50 m: separated
    mon = SeparationMonitor()
    mon.step(0.0, x, np.ones((3, 1), bool))
    assert mon.report()["losses"] == 0
    same = np.zeros((1, 2, 4))           # two agents of one platoon on top of each other
    mon = SeparationMonitor()
    mon.step(0.0, same, np.ones((1, 2), bool))
    assert mon.report()["losses"] == 0
    x[2, 0, :3] = [0.0, 49.9, 149.9]
    mon = SeparationMonitor()
    mon.step(0.0, x, np.ones((3, 1), bool))
    ev = mon.report()["events"]
    assert [(e["agent_a"], e["agent_b"]) for e in ev] == [([0, 0], [2, 0])]
    assert_allclose(ev[0]["min_lateral_m"], 49.9, rtol=1e-12, atol=1e-12)


def test_separation_monitor_scales_without_all_pairs(rng):
    # Lowry density (100 agents per km^2) over 40 km^2, 8 layers: 4,000 agents in 500
    # platoons; an all-pairs matrix is not needed to find the few close pairs.
    P, n = 500, 8
    x = np.zeros((P, n, 4))
    x[..., :2] = rng.uniform(0, 6325.0, (P, n, 2))
    x[..., 2] = (150.0 + 150.0 * rng.integers(0, 8, P))[:, None]
    mon = SeparationMonitor()
    mon.step(0.0, x, np.ones((P, n), bool))
    got = {tuple(map(tuple, (e["agent_a"], e["agent_b"]))) for e in mon.report()["events"]}
    # Oracle: a brute-force check restricted to one coarse grid cell pair at a time is still
    # all-pairs; here we check every reported pair is a true loss, and count with a sort-based
    # sweep over x (independent of the k-d tree).
    flat = x.reshape(-1, 4)
    order = np.argsort(flat[:, 0])
    expected = set()
    for a_pos, a in enumerate(order):
        for b in order[a_pos + 1:]:
            if flat[b, 0] - flat[a, 0] >= 50.0:
                break
            if a // n == b // n:
                continue
            d = flat[a] - flat[b]
            if np.hypot(d[0], d[1]) < 50.0 and abs(d[2]) < 150.0:
                expected.add(tuple(sorted([(int(a // n), int(a % n)), (int(b // n), int(b % n))])))
    assert got == expected and len(expected) > 0
    # No (platoons x platoons) work array is kept for a fleet the broad phase does not serve
    # (at 55,000 platoons per shard it was a 3 GB mask, 10 GB peak per worker).
    assert P > SeparationMonitor._MAX_BOX_GROUPS and mon._sel["upper"] is None


def test_conformance_monitor_reports_wrong_way_interval():
    spec = parse_airspace({"type": "zones", "platoons": 3, "agents": [2], "ring_platoons": 3})
    mon = ConformanceMonitor(spec.zone_arrays())
    x = np.zeros((3, 2, 4))
    for a, platoon in zip(spec.assignments, spec.platoon_specs):
        s0 = platoon.start_s_m
        path = platoon.path.build()
        s = np.array([s0, s0 - 50.0])
        x[a.platoon, :, :2] = path.point(s)
        x[a.platoon, :, 2] = a.altitude_m
        x[a.platoon, :, 3] = path.heading(s)
    active = np.ones((3, 2), bool)
    for k in range(8):
        xk = x.copy()
        if 2 <= k <= 5:
            xk[1, 1, 3] += np.pi  # platoon 1, agent 1 turns round
        mon.step(float(k), xk, active)
    rep = mon.report()
    assert rep["violations"] == 1 and rep["by_platoon"] == {"1": 1}
    (ev,) = rep["events"]
    assert (ev["platoon"], ev["agent"], ev["check"], ev["start_s"], ev["end_s"]) == (1, 1, "wrong_way", 2.0, 5.0)
    assert_allclose(ev["worst"], np.pi, rtol=1e-9, atol=1e-9)
    assert ev["zone"] == "ring 1 (cw)"


def test_monitor_argument_errors():
    with pytest.raises(ValueError, match="lateral_m"):
        SeparationMonitor(lateral_m=-1.0)
    with pytest.raises(ValueError, match="every"):
        SeparationMonitor(every=0)
    with pytest.raises(TypeError, match="ZoneArrays"):
        ConformanceMonitor({"kind": []})
    mon = ConformanceMonitor(parse_airspace({"type": "layers", "platoons": 2}).zone_arrays())
    with pytest.raises(ValueError, match="has no zone"):
        mon.step(0.0, np.zeros((3, 1, 4)), np.ones((3, 1), bool))


def _walk(rng, B, n, steps, step_m, area_m=400.0, converge=0.0, z_step_m=2.0):
    """Platoons in lines on three altitudes, drifting to the centre of the area while they
    random-walk: far apart first, then into each other's way."""
    x = np.zeros((B, n, 4))
    x[..., 0] = rng.uniform(0, area_m, B)[:, None] + 30.0 * np.arange(n) * rng.choice([-1, 1], B)[:, None]
    x[..., 1] = rng.uniform(0, area_m, B)[:, None] + 30.0 * np.arange(n)
    x[..., 2] = rng.choice([150.0, 300.0, 400.0], B)[:, None]
    drift = converge * (0.5 * area_m - x[:, :1, :2]) / steps
    out = []
    for _ in range(steps):
        x = x.copy()
        x[..., :2] += drift + rng.normal(0, step_m, (B, n, 2))
        x[..., 2] += rng.normal(0, z_step_m, (B, 1))
        out.append(x)
    return out


@pytest.mark.parametrize("step_m, area_m, converge, z_step_m", [
    (0.5, 400.0, 0.0, 2.0), (3.0, 400.0, 0.0, 2.0), (12.0, 400.0, 0.0, 2.0), (0.5, 3000.0, 1.0, 2.0),
    (3.0, 1500.0, 0.5, 0.0), (0.5, 1200.0, 0.6, 0.0),
])
def test_separation_broad_phase_equals_kd_tree(rng, step_m, area_m, converge, z_step_m):
    # The box broad phase with its cached candidates (small moves: reused, large: rebuilt)
    # reports exactly what the k-d tree over all agents reports, step by step.
    B, n = 9, 6
    active = np.ones((B, n), bool)
    active[4, 3:] = False
    fast = SeparationMonitor()
    tree = SeparationMonitor()
    tree._MAX_BOX_GROUPS = 0  # always the k-d tree
    fleet = SeparationMonitor(platoon_of=np.repeat(np.arange(B), n).reshape(1, B * n),
                              index_of=np.tile(np.arange(n), B).reshape(1, B * n))
    for k, x in enumerate(_walk(rng, B, n, 60, step_m, area_m, converge, z_step_m)):
        for mon in (fast, tree):
            mon.step(0.1 * k, x, active)
        fleet.step(0.1 * k, x.reshape(1, B * n, 4), active.reshape(1, B * n))
    ref = tree.report()
    assert ref["losses"] > 0, "the walk should produce losses"
    assert fast.report() == ref
    assert fleet.report() == ref
    assert_allclose(fast.min_lateral_m, tree.min_lateral_m, rtol=0, atol=0)


def test_conformance_check_matches_per_call_function(rng):
    # The prepared check (layers only: the ring/radial branch skipped) gives the values of
    # the general branch and of conformance().
    zones = parse_airspace({"type": "layers", "platoons": 5, "agents": [3]}).zone_arrays()
    platoon = np.repeat(np.arange(5), 3)
    x = np.column_stack([rng.uniform(-500, 500, 15), rng.uniform(-500, 500, 15),
                         zones.altitude[platoon] + rng.normal(0, 60, 15), rng.uniform(-np.pi, np.pi, 15)])
    check = A.ConformanceCheck(zones, platoon)
    assert not check.any_zone
    general = A.ConformanceCheck(zones, platoon)
    general.any_zone = True
    got, ref, fun = check(x), general(x), A.conformance(x, zones, platoon)
    assert set(got) == set(A.CHECKS)
    for name in A.CHECKS:
        for a, b, c in zip(got[name], ref[name], fun[name]):
            assert_allclose(a, b, rtol=0, atol=0)
            assert_allclose(a, c, rtol=0, atol=0)
    assert got["heading"][0].any() and got["altitude"][0].any()
    with pytest.raises(ValueError, match=r"x must have shape \(15, 4\)"):
        check(x[:3])


@pytest.mark.parametrize("dz", [150.0, 149.999, 0.0])
def test_separation_grid_of_a_fleet_equals_kd_tree(rng, monkeypatch, dz):
    # A fleet (>= KERNEL_MIN_SIZE agents) on a lattice of exactly 50 m (pairs at the lateral
    # minimum: no loss) with jittered agents (losses), the platoons alternating dz in
    # altitude: the grid reports what the k-d tree reports.
    import platoon.monitors as M

    B, n = 300, 8
    x = np.zeros((B, n, 4))
    lattice = 50.0 * np.arange(B * n)
    x[..., 0] = (lattice % 2000.0).reshape(B, n)
    x[..., 1] = (50.0 * (lattice // 2000.0)).reshape(B, n)
    x[::2, :, :2] += rng.normal(0, 8.0, (B // 2 + B % 2, n, 2))
    x[..., 2] = 300.0 + dz * (np.arange(B) % 2)[:, None]
    active = np.ones((B, n), bool)
    active[::7, 5:] = False
    reports = []
    for size in (M.KERNEL_MIN_SIZE, 10**9):
        monkeypatch.setattr(M, "KERNEL_MIN_SIZE", size)
        mon = SeparationMonitor()
        for k in range(3):
            mon.step(0.1 * k, x + 3.0 * k, active)
        reports.append((mon.report(), mon.min_lateral_m))
    assert reports[0][0]["losses"] > 0
    assert reports[0] == reports[1]
