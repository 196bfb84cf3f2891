"""The fleet stages' fast paths give the numbers of the NumPy expressions they replace, bit for bit.

Oracles: the NumPy originals (kept in the code or written out here): the keyed normals of
:meth:`KeyedNormals.normal`, the invariant prediction's composed ``Q_acc``, the per-path
:meth:`Straight.project`, the keyed measurements drawn with negligible noise first.
"""
from dataclasses import fields, replace

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from platoon import metrics
from platoon.deferred import DeferredEKF
from platoon.ekf import _block_diag_index
from platoon.fleet_kernels import add_diagonal_blocks, invariant_idle, invariant_rows, take_rows
from platoon.loader import load_functions
from platoon.paths import Circle, Straight
from platoon.sensors import (
    SensorNoise,
    find_radar_pairs,
    simulate_measurements,
    wrap_angle,
    wrap_in_place,
)
from platoon.simulate import KeyedNormals, _keyed_measurements


@pytest.mark.parametrize("ncomp", [0, 2, 3])
@pytest.mark.parametrize("m", [5000, 7])
def test_keyed_rows_are_the_keyed_normals(rng, ncomp, m):
    keyed = KeyedNormals(2**63 + 12345)
    k1 = rng.integers(0, 2**40, m)
    k2 = rng.integers(0, 5000, m)
    got = keyed.rows((3, 987654321), k1, k2, ncomp)
    if ncomp:
        ref = keyed.normal(3, 987654321, k1[:, None], k2[:, None], np.arange(ncomp))
    else:
        ref = keyed.normal(3, 987654321, k1, k2)
    assert got.shape == ref.shape
    assert_array_equal(got, ref)
    if m > 100:
        assert abs(got.mean()) < 5 / np.sqrt(got.size) and abs(got.std() - 1) < 0.05


@pytest.mark.parametrize("size", [3000, 10])
def test_wrap_in_place_is_wrap_angle(rng, size):
    edge = [np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 2 * np.pi, -2 * np.pi, 0.0, -0.0, np.nan, np.inf,
            -np.inf, 1e300, -1e300, 5e-324, np.nextafter(np.pi, 4), np.nextafter(-np.pi, -4)]
    a = np.concatenate([edge, rng.normal(0, 10, size), rng.normal(0, 1e6, size),
                        np.arange(-50, 50) * (np.pi / 2)])
    m = np.stack([a, -a, a * 0.5], axis=1)
    ref = wrap_angle(m[:, 1:])
    wrap_in_place(m[:, 1:])
    assert_array_equal(m[:, 1:], ref)
    assert_array_equal(np.signbit(m[:, 1:]), np.signbit(ref))
    assert_array_equal(m[:, 0], a)


def test_invariant_rows_and_idle_are_the_numpy_where_and_sum(rng):
    m = 301
    active = rng.random(m) < 0.8
    rows, idle = np.flatnonzero(active), np.flatnonzero(~active)
    acc, out = np.full((m, 4, 4), np.nan), np.full((m, 4), np.nan)
    ref = None
    for step in range(4):
        qi = rng.normal(size=(m, 16))
        x, x_next = rng.normal(size=(m, 4)), rng.normal(size=(m, 4))
        Qd = qi.reshape(m, 4, 4) * active[:, None, None]
        Qd = 0.5 * (Qd + Qd.transpose(0, 2, 1))
        ref = Qd if ref is None else ref + Qd
        # The active rows in two calls (as two chunks), their values compacted.
        for part in (rows[:7], rows[7:]):
            invariant_rows(x_next[part], qi[part], part, out, acc, step == 0)
        invariant_idle(x, idle, out, acc, step == 0)
        assert_array_equal(acc, ref)
        assert_array_equal(out, np.where(active[:, None], x_next, x))


def test_take_rows_is_numpy_take(rng):
    src = rng.normal(size=(50, 4))
    rows = np.sort(rng.choice(50, 20, replace=False))
    dst = np.empty((20, 4))
    take_rows(src, rows, dst)
    assert_array_equal(dst, np.take(src, rows, axis=0))


def test_add_diagonal_blocks_is_the_fancy_indexed_addition(rng):
    B, n = 7, 5
    P = rng.normal(size=(B, 4 * n, 4 * n))
    Q = rng.normal(size=(B, n, 4, 4))
    before = P.copy()
    ref = P.copy()
    ref.reshape(B, -1)[:, _block_diag_index(n).ravel()] += Q.reshape(B, -1)
    add_diagonal_blocks(P, Q)
    assert_array_equal(P, ref)
    changed = P != before
    assert changed.sum() == B * n * 16  # the diagonal blocks, nothing else


@pytest.mark.parametrize("kernel, chunk, threads", [(True, None, 1), (True, 3, 1), (True, 3, 2),
                                                    (False, None, 1)])
def test_deferred_invariant_prediction_is_the_composed_sum(rng, monkeypatch, kernel, chunk, threads):
    monkeypatch.setattr("platoon.deferred.KERNEL_MIN_SIZE", 1 if kernel else 10**9)
    if chunk is not None:  # several chunks (and a short last one) per part, parts on threads
        monkeypatch.setattr("platoon.deferred.CHUNK_ROWS", chunk)
        monkeypatch.setattr("platoon.parallel.MIN_ROWS", 8)
        monkeypatch.setenv("PLATOON_THREADS", str(threads))
    B, n = 4, 5
    fns = load_functions()
    x0 = np.zeros((B, n, 4))
    x0[..., 0] = -40.0 * np.arange(n) + rng.normal(0, 3, (B, n))
    x0[..., 1] = rng.normal(0, 5, (B, n))
    x0[..., 2] = 300.0
    x0[..., 3] = rng.normal(0, 0.3, (B, n))
    active = np.ones((B, n), bool)
    active[1, 3:] = False
    P0 = np.broadcast_to(np.diag([1.0, 1.5, 0.8, 4e-4]), (B, n, 4, 4)).copy()
    kw = dict(q_v=0.25, q_omega=4.2e-5, noise=SensorNoise(), active=active, functions=fns,
              kind="invariant", prediction="exact", gate_probability="off")
    ekf = DeferredEKF(x0, P0, **kw)
    ref = DeferredEKF(x0, P0, **kw)
    # The general composition (the loop of DeferredEKF.predict before the kernel), by hand.
    x, Q = ref.x.copy(), None
    for k in range(7):
        u = np.stack([30 + rng.normal(0, 1, (B, n)), rng.normal(0, 0.02, (B, n))], axis=-1)
        ekf.predict(u, 0.1, 2)
        for _ in range(2):
            x_next, Phi, Qd, _ = ref._substep_terms(x, u, 0.05)
            assert Phi is None
            Qd = 0.5 * (Qd + Qd.transpose(0, 1, 3, 2))
            Q = Qd if Q is None else Q + Qd
            x = x_next
        assert_array_equal(ekf.x, x)
        assert ekf.pending_substeps == 2 * (k + 1)
    P = ref._P_now.copy()
    P.reshape(B, -1)[:, ref._diag_idx] += Q.reshape(B, -1)
    assert_array_equal(ekf._P, P)


@pytest.mark.parametrize("kernel", [True, False])
def test_fleet_of_straight_paths_projects_as_each_path(rng, monkeypatch, kernel):
    monkeypatch.setattr("platoon.sensors.KERNEL_MIN_SIZE", 1 if kernel else 10**9)
    B, n, T = 40, 6, 5
    paths = [Straight(rng.normal(size=2) * 1e4, rng.uniform(-4, 4), 18000.0) for _ in range(B)]
    paths[3] = paths[8] = Straight((5.0, 6.0), 1.0)  # one path shared by two platoons
    paths[10] = Circle((0.0, 0.0), 300.0)
    p = rng.normal(size=(T, B, n, 2)) * 3e4
    p[1, 4, 2] = np.nan
    active = rng.random((B, n)) < 0.85
    got = metrics.path_errors(paths, p, active)
    ref = [np.full((T, B, n), np.nan) for _ in range(3)]
    for b, path in enumerate(paths):
        ok = active[b][None] & np.isfinite(p[:, b]).all(axis=-1)
        s, e = path.project(p[:, b][ok])
        for out, v in zip(ref, (s, e, path.heading(s))):
            out[:, b][ok] = v
    for g, r in zip(got, ref):
        assert_array_equal(g, r)


def test_noise_free_model_values_plus_keyed_noise_as_before(rng):
    B, n = 6, 5
    fns = load_functions()
    x = np.zeros((B, n, 4))
    x[..., 0] = -30.0 * np.arange(n) + rng.normal(0, 2, (B, n))
    x[..., 1] = rng.normal(0, 5, (B, n))
    x[..., 2] = 300.0  # one altitude: every radar elevation is exactly 0
    x[..., 3] = rng.normal(0, 3, (B, n))
    active = np.ones((B, n), bool)
    active[2, 4] = False
    gps = np.zeros((B, n), bool)
    gps[:, 0] = True
    pairs = find_radar_pairs(x, active, 105.0, "all")
    noise = SensorNoise()
    keyed, pid = KeyedNormals(11), np.arange(100, 100 + B)
    kw = dict(gps_mask=gps, altimeter=True, radar_pairs=pairs, functions=fns)
    # Before: the noise of the model values made negligible, then the keyed noise.
    tiny = replace(noise, **{f.name: 1e-200 for f in fields(noise) if f.name not in ("rho_air", "g")})
    old = simulate_measurements(x, active, tiny, np.random.default_rng(0), **kw)
    new = simulate_measurements(x, active, noise, np.random.default_rng(0), noise_free=True, **kw)
    assert (new.radar_y[:, 2] == 0).all() and new.radar_y.shape[0] > 0
    a = _keyed_measurements(old, keyed, 7, pid, noise)
    b = _keyed_measurements(new, keyed, 7, pid, noise)
    for name in ("gps_y", "alt_y", "radar_y"):
        assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)


@pytest.mark.parametrize("parts", [2, 3])
def test_split_plan_writes_the_numbers_of_one_call(rng, monkeypatch, parts):
    from platoon import parallel

    monkeypatch.setattr(parallel, "MIN_ROWS", 8)
    fns = load_functions()
    n = 1001
    wide = rng.normal(size=(n, 7))
    X = wide[:, 1:5]  # strided rows
    X[:, 3] *= 3.0
    U = np.column_stack([30 + rng.normal(size=n), rng.normal(0, 0.05, n)])
    H, q = np.array([0.1]), np.array([0.25, 4.2e-5])
    one = fns.motion_exact.plan([X, U, H, q])()
    split = parallel.SplitPlan(fns.motion_exact, [X, U, H, q], parts=parts)
    assert split.parts == (parts if fns.source == "compiled" else 1)
    for _ in range(2):  # the buffers are re-read on every call
        got = split()
        for g, r in zip(got, one):
            assert_array_equal(g, r)
        X += 1.0
        one = fns.motion_exact.plan([X, U, H, q])()


@pytest.mark.parametrize("value", ["0", "two", "-1"])
def test_platoon_threads_must_be_a_positive_integer(monkeypatch, value):
    from platoon import parallel

    monkeypatch.setenv("PLATOON_THREADS", value)
    with pytest.raises(ValueError, match="PLATOON_THREADS must be an integer >= 1"):
        parallel.threads()
    monkeypatch.setenv("PLATOON_THREADS", "3")
    assert parallel.threads() == 3


def test_fleet_pairs_finish_the_records_as_numpy(rng, monkeypatch):
    import platoon.simulate as sim

    T, B, n = 7, 30, 6
    x = np.zeros((T, B, n, 4))
    x[..., 0] = -40.0 * np.arange(n) + rng.normal(0, 15, (T, B, n))
    x[..., 1] = rng.normal(0, 3, (T, B, n))
    x[..., 2] = 300.0 + rng.normal(0, 1, (T, B, n))
    x[3:, 4, 2] = x[3:, 4, 1] + 0.5  # agents 1 and 2 of platoon 4 collide from t = 3
    x[1, 5, 3, 0] = np.nan
    active = rng.random((B, n)) < 0.9
    active[4, :3] = True
    cov = np.abs(rng.normal(1, 0.1, (T, B, 3 * n)))
    cov[:, :, 2 * n:] = 0.01
    cov[2, 7, :n] = 0.0  # singular x-y blocks (NEES inf/NaN) on platoon 7's slots at t = 2
    cov[2, 7, 2 * n:] = 0.0
    active[7] = False

    def run(size):
        monkeypatch.setattr(sim, "KERNEL_MIN_SIZE", size)
        rec = {"x_true": x.copy(), "x_est": x + rng.normal(0, 1, x.shape) * 0, "x_target": np.zeros((T, B, 4)),
               "v_cmd": np.ones((T, B, n)), "omega_cmd": np.zeros((T, B, n))}
        collisions = sim._finish_records(rec, cov.copy(), active, np.ones(B, bool), 1.0, 0.1)
        return rec, collisions

    got, c_got = run(1)
    ref, c_ref = run(10**9)  # (KERNEL_MIN_SIZE compares with the B n slots)
    assert c_got == c_ref and any(c["platoon"] == 4 and c["agents"] == [1, 2] for c in c_ref)
    for name in ("separation", "min_separation", "nees_xy"):
        assert_array_equal(got[name], ref[name], err_msg=name)
    assert np.isnan(ref["min_separation"][1, 5]) and np.isfinite(np.delete(ref["min_separation"][0], 7)).all()


@pytest.mark.parametrize("size", [1, 10**9])
def test_finish_records_refuses_a_covariance_not_positive_definite(rng, monkeypatch, size):
    import platoon.simulate as sim
    from platoon.ekf import CovarianceError

    monkeypatch.setattr(sim, "KERNEL_MIN_SIZE", size)
    T, B, n = 3, 4, 3
    x = rng.normal(0, 100, (T, B, n, 4))
    cov = np.ones((T, B, 3 * n))
    cov[:, :, 2 * n:] = 0.0
    cov[1, 2, 2 * n + 1] = 1.5  # |cov px-py| > sqrt(var px var py): not positive definite
    rec = {"x_true": x, "x_est": x.copy(), "x_target": np.zeros((T, B, 4)),
           "v_cmd": np.ones((T, B, n)), "omega_cmd": np.zeros((T, B, n))}
    with pytest.raises(CovarianceError, match=r"t = 0.1 s \(estimator 2, slot 1"):
        sim._finish_records(rec, cov, np.ones((B, n), bool), np.ones(B, bool), 1.0, 0.1)


def test_threads_default_to_one(monkeypatch):
    from platoon import parallel

    monkeypatch.delenv("PLATOON_THREADS", raising=False)
    assert parallel.threads() == 1
    assert parallel._parts(10**6) == [(0, 10**6)]


def test_row_parts_run_in_a_forked_child(monkeypatch):
    import multiprocessing as mp

    from platoon import parallel

    monkeypatch.setattr(parallel, "MIN_ROWS", 4)
    monkeypatch.setenv("PLATOON_THREADS", "2")
    out = np.zeros(100)

    def work(lo, hi):
        out[lo:hi] = np.arange(lo, hi)

    parallel.for_row_parts(100, work)  # the parent's pool exists now
    assert_array_equal(out, np.arange(100))
    ctx = mp.get_context("fork")
    p = ctx.Process(target=parallel.for_row_parts, args=(100, work))
    p.start()
    p.join(30)
    assert p.exitcode == 0


def _trail_fleet(rng, B, n, spacing=40.0):
    """Platoons in trail (agents ``spacing`` m apart, jittered), some slots inactive, two coincident."""
    x = np.zeros((B, n, 4))
    x[..., 0] = 1000.0 * rng.integers(0, 30, (B, 1)) - spacing * np.arange(n) + rng.normal(0, 15, (B, n))
    x[..., 1] = 1000.0 * rng.integers(0, 30, (B, 1)) + rng.normal(0, 15, (B, n))
    x[..., 2] = 150.0 * rng.integers(1, 4, (B, 1)) + rng.normal(0, 20, (B, n))
    x[..., 3] = rng.uniform(-np.pi, np.pi, (B, n))
    active = np.ones((B, n), bool)
    sizes = rng.integers(n - 3, n + 1, B)
    active[np.arange(n)[None, :] >= sizes[:, None]] = False
    x[3, 1, :3] = x[3, 0, :3]  # a collision: a pair at distance 0
    return x, active


def test_slot_pairs_are_the_kd_tree_pairs(rng, monkeypatch):
    from platoon import sensors

    x, active = _trail_fleet(rng, 300, 10)
    x[7, :2, :3] = [[1000.0, 2000.0, 300.0], [1105.0, 2000.0, 300.0]]  # exactly at the range: a pair
    x[8, :2, :3] = [[1000.0, 2000.0, 300.0], [1000.0, 2000.0, 405.00000000001]]  # just beyond
    got = find_radar_pairs(x, active, 105.0, "all")
    pairs = set(zip(*(a.tolist() for a in got)))
    assert {(7, 0, 1), (7, 1, 0)} <= pairs and (8, 0, 1) not in pairs
    monkeypatch.setattr(sensors, "SLOT_PAIRS_MAX_SLOTS", 0)  # the k-d tree
    ref = find_radar_pairs(x, active, 105.0, "all")
    assert got[0].size > 3000
    for g, r in zip(got, ref):
        assert g.dtype == r.dtype
        assert_array_equal(g, r)


def test_pair_rows_gather_and_keep_as_numpy(rng):
    from platoon.fleet_kernels import pair_rows

    x, active = _trail_fleet(rng, 300, 10)
    pb, pi, pj = find_radar_pairs(x, active, 105.0, "all")
    xi, xj = np.empty((pb.size, 4)), np.empty((pb.size, 4))
    keep, kept = pair_rows(x, pb, pi, pj, 1e-3, xi, xj)
    assert_array_equal(xi, x[pb, pi])
    assert_array_equal(xj, x[pb, pj])
    ref = np.linalg.norm(x[pb, pi, :3] - x[pb, pj, :3], axis=-1) > 1e-3
    assert_array_equal(keep, ref)
    assert kept == ref.sum() == pb.size - 2  # the coincident pair, both ways


@pytest.mark.parametrize("ncomp", [0, 2, 3])
@pytest.mark.parametrize("m", [5000, 9])
@pytest.mark.parametrize("subset", [False, True])
def test_add_rows_is_y_plus_keyed_rows_times_scale(rng, ncomp, m, subset):
    keyed = KeyedNormals(99)
    M = 2 * m if subset else m
    rows = np.sort(rng.choice(M, m, replace=False)) if subset else None
    k1, k2 = rng.integers(0, 2**40, m), rng.integers(0, 5000, m)
    shape = (M, ncomp) if ncomp else (M,)
    y = rng.normal(0, 100, shape)
    scale = rng.uniform(0.1, 3, ncomp) if ncomp else 2.5
    z = keyed.rows((4, 77), k1, k2, ncomp) * scale
    ref = y.copy()
    if subset:
        ref[rows] = y[rows] + z
    else:
        ref = y + z
    out = np.full(shape, -1.0) if subset else np.empty(shape)
    if subset:
        out[...] = y
    keyed.add_rows((4, 77), k1, k2, ncomp, y, scale, out, rows=rows)
    assert_array_equal(out, ref)
    keyed.add_rows((4, 77), k1, k2, ncomp, y, scale, y, rows=rows)  # in place
    assert_array_equal(y, ref)


def test_agent_major_is_the_permuted_transpose(rng):
    from platoon.fleet_kernels import agent_major

    out = rng.normal(size=(50, 7, 4))
    t = np.empty((7, 50, 4))
    perm = rng.permutation(50)
    agent_major(out, perm, t)
    assert_array_equal(t, out[perm].transpose(1, 0, 2))


@pytest.mark.parametrize("limit", [None, 0.05])
def test_fleet_guidance_commands_are_the_numpy_ones(rng, monkeypatch, limit):
    # The chain's compiled passes against its NumPy path (same generated functions), with
    # inactive slots, leaders on targets and on direct turn rates, a turn-rate limit.
    from platoon import guidance
    from platoon.guidance import Guidance

    fns = load_functions()
    x, active = _trail_fleet(rng, 300, 10)
    x[3, 1, :3] += 5.0  # no coincident agents here (that case leaves the fast path)
    B = x.shape[0]
    kw = dict(r_d=rng.uniform(40, 60, B), v_d=rng.uniform(20, 30, B),
              leader_target=rng.random(B) < 0.5,
              x_target=x[:, 0] + np.array([60.0, 5.0, 0.0, 0.1]), omega_leader=rng.normal(0, 0.02, B))
    law = Guidance(fns, turn_rate_limit=limit, v_max=1e3)
    got = law.commands(x, active, **kw)
    assert law._chain(B, x.shape[1]).run(x, active, kw["r_d"], kw["v_d"], kw["leader_target"],
                                         kw["x_target"], kw["omega_leader"]) is not None
    monkeypatch.setattr(guidance, "KERNEL_MIN_SIZE", 10**9)
    ref = Guidance(fns, turn_rate_limit=limit, v_max=1e3).commands(x, active, **kw)
    for name in ("v", "omega", "v_target"):
        assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    assert (got.omega[~active] == 0).all() and np.abs(got.omega[active]).max() > 0


def _metro_steps(fns, steps, **over):
    from platoon.config import load_scenario
    from platoon.monitors import monitors_for
    from platoon.simulate import Simulation

    cfg = load_scenario("metro", {"airspace.platoons": 250, "duration_s": 3.0, **over})  # 2,250 slots
    sim = Simulation(cfg, seed=cfg.seed, monitors=monitors_for(cfg), functions=fns)
    for _ in range(steps):
        sim.step()
    return sim


def test_fleet_stages_step_as_the_numpy_stages(monkeypatch):
    # A metro fleet through an update and a monitor check: the compiled passes and helper
    # threads of guidance, truth, measurements, monitor and record against the NumPy
    # expressions (the estimator's own passes in both runs).
    from platoon import guidance, monitors, sensors, simulate

    fns = load_functions()
    fast = _metro_steps(fns, 11)
    for mod in (simulate, sensors, guidance, monitors):
        monkeypatch.setattr(mod, "KERNEL_MIN_SIZE", 10**9)
    ref = _metro_steps(fns, 11)
    assert fast._helper is not None and ref._helper is None  # the noise was drawn ahead
    assert_array_equal(fast.x, ref.x)
    assert_array_equal(fast.ekf.x, ref.ekf.x)
    assert_array_equal(fast.ekf.xy_covariance(), ref.ekf.xy_covariance())
    assert [m.report() for m in fast.monitors] == [m.report() for m in ref.monitors]


def test_fleet_run_goes_on_in_a_forked_child():
    import multiprocessing as mp

    fns = load_functions()
    sim = _metro_steps(fns, 3)  # the helper thread is drawing step 3's noise now
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child():
        sim.step()
        send.send(sim.x)

    p = ctx.Process(target=child)
    p.start()
    got = recv.recv() if recv.poll(60) else None
    p.join(30)
    assert p.exitcode == 0 and got is not None
    sim.step()
    assert_array_equal(got, sim.x)


def test_estimator_blocks_take_their_rows_as_one_filter(monkeypatch):
    # Blocks of 64 filters (their rows cut from the sorted measurements) against one batch of
    # all 250: the same per-platoon filters, to the rounding of the batched sums.
    from platoon import simulate

    fns = load_functions()
    one = _metro_steps(fns, 10)
    monkeypatch.setattr(simulate, "ESTIMATOR_BLOCK", 64)
    blocks = _metro_steps(fns, 10)
    assert len(blocks.ekf.blocks) == 4 and not hasattr(one.ekf, "blocks")
    rc = blocks.recorder  # the sample after the update, written by the blocks
    assert_array_equal(rc.buf.rec["x_est"][rc.local[10]], blocks.ekf.x.reshape(blocks.x.shape))
    assert_allclose(blocks.ekf.x, one.ekf.x, rtol=1e-12, atol=1e-9)
    assert_allclose(blocks.ekf.xy_covariance(), one.ekf.xy_covariance(), rtol=1e-10, atol=1e-12)
def test_diagonal_blocks_added_as_numpy(rng):
    # The deferred prediction's Q_acc added to the covariance's diagonal blocks: the fancy-indexed
    # NumPy addition, bit for bit.
    from platoon.ekf import _block_diag_index
    from platoon.fleet_kernels import add_diagonal_blocks

    B, n = 5, 3
    P, Q = rng.normal(size=(B, 4 * n, 4 * n)), rng.normal(size=(B, n, 4, 4))
    want = P.copy()
    want.reshape(B, -1)[:, _block_diag_index(n).ravel()] += Q.reshape(B, -1)
    add_diagonal_blocks(P, Q)
    assert_array_equal(P, want)
