"""The staged simulation loop gives the numbers of the monolithic loop it replaced.

The reference sums below were recorded by running the monolithic ``simulate()`` of commit
da1c0c0 (``git show da1c0c0:platoon/simulate.py``, before the loop was split into stages,
with h-clean's one ``wrap_angle`` in place of its two inline wraps) on the modules of this
branch (estimator of h-ekf, generated functions), same scenarios, same seeds: ``(sum, sum of squares)`` of each recorded
variable over every time, platoon and agent (NaN skipped). The math of the stages is the math
of that loop, so they agree to rounding (rtol 1e-12).
"""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.config import load_scenario
from platoon.monitors import monitors_for
from platoon.simulate import simulate

CASES = {
    "layers": ("layers", {"airspace.platoons": 3, "duration_s": 4.0}),
    "figure8-euler": ("figure8", {"duration_s": 4.0, "estimator.kind": "ekf",
                                  "estimator.prediction": "euler"}),
    "dynamic": ("dynamic-separation", {"duration_s": 4.0}),
    "gps-gap-oc": ("gps-gap", {"duration_s": 4.0, "estimator.kind": "oc-ekf"}),
    "fleet-scope": ("layers", {"airspace.platoons": 3, "duration_s": 3.0, "estimator.scope": "fleet"}),
}

REFERENCE = {
    "layers": {
        "x_true": (-10663978.934948325, 84673190642.08463),
        "x_est": (-10663773.372856606, 84669661982.80624),
        "variance_px": (580.4182369944785, 449.65630986066003),
        "covariance_pxpy": (-4.221917103740116, 4.41746477015608),
        "nees_xy": (1919.8945170638292, 6227.337419047384),
        "v_cmd": (32229.718300753353, 962036.719930664),
        "omega_cmd": (1.2358422192062237, 2.825057863884615),
        "r_d": (6150.0, 307500.0),
        "nis": (1244.9235864527836, 134422.2703297532),
        "separation": (49078.62015570661, 2448536.90576513),
    },
    "figure8-euler": {
        "x_true": (-31003.25037238423, 17334786.235729314),
        "x_est": (-30855.4773361668, 17361763.201151773),
        "variance_px": (190.75553773640794, 140.67689383090848),
        "covariance_pxpy": (9.270546425825993, 0.5754803446679737),
        "nees_xy": (920.2163815886945, 4782.0984810804475),
        "v_cmd": (10890.142582574907, 329736.2153426723),
        "omega_cmd": (-26.30559361572205, 35.17257441825338),
        "r_d": (2050.0, 102500.0),
        "nis": (261.2980597864426, 17429.838102820282),
        "separation": (16316.746976755541, 812464.4860468158),
    },
    "dynamic": {
        "x_true": (6480.613695655788, 7699769.277704626),
        "x_est": (6706.870991372088, 7729570.121608922),
        "variance_px": (209.48086319076006, 158.7844144093734),
        "covariance_pxpy": (-2.7126606296971914, 6.07047650836135),
        "nees_xy": (834.9756337558736, 3770.9921222813077),
        "v_cmd": (10847.151478203048, 326930.7750941626),
        "omega_cmd": (2.962381669638263, 9.224524105581079),
        "r_d": (1230.6427138146635, 36938.591705242885),
        "nis": (260.88970192958897, 17675.408210465866),
        "separation": (9871.185835954082, 297274.08877691),
    },
    "gps-gap-oc": {
        "x_true": (-34021.04450997154, 17508414.34373088),
        "x_est": (-34475.47241852556, 17534297.527614854),
        "variance_px": (214.3661712837331, 163.80849517388532),
        "covariance_pxpy": (-9.011015754209609, 7.58352871115855),
        "nees_xy": (473.78255086923014, 1035.0198573839207),
        "v_cmd": (10738.035228442934, 320398.2549101296),
        "omega_cmd": (6.157832543585036, 0.6019871033266315),
        "r_d": (2050.0, 102500.0),
        "nis": (230.64120049474437, 13764.470151115247),
        "separation": (16373.99227365729, 817573.1523226007),
    },
    "fleet-scope": {
        "x_true": (-8077202.613352611, 64238735363.72982),
        "x_est": (-8077030.596703759, 64236141329.46343),
        "variance_px": (478.4757116978967, 398.23358825828393),
        "covariance_pxpy": (-1.979444619707421, 2.1821207770795725),
        "nees_xy": (1351.917324620284, 4115.531483170522),
        "v_cmd": (24211.012856926238, 723840.5128485983),
        "omega_cmd": (0.9552265732205423, 2.589871089692608),
        "r_d": (4650.0, 232500.0),
        "nis": (942.0199735796422, 297721.5874396997),
        "separation": (37109.631032657526, 1851410.654702169),
    },
}


def _sums(result):
    ds = result.dataset
    out = {}
    for v in REFERENCE["layers"]:
        a = np.asarray(ds[v].values, float)
        out[v] = (float(np.nansum(a)), float(np.nansum(a * a)))
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_staged_loop_reproduces_the_monolithic_loop(case, monkeypatch):
    # The estimator's batched numpy path, the arithmetic the reference numbers were made with
    # (the compiled kernels of platoon.kernels round differently; tests/platoon/test_kernels.py
    # holds them to this path).
    monkeypatch.setattr("platoon.ekf._USE_KERNELS", False)
    name, overrides = CASES[case]
    cfg = load_scenario(name, overrides=overrides)
    monitors = monitors_for(cfg) if cfg.airspace is not None else ()
    got = _sums(simulate(cfg, monitors=monitors))
    # The fleet-wide filter (432 states) inverts through LAPACK on one thread beside NumPy's
    # OpenBLAS pool (platoon.lapack_pool); the references were made with two: a blocked
    # factorization's rounding depends on its thread split (measured: 4e-12 relative on the
    # variance sums, 3e-10 absolute on the x-y covariance sum, a sum of terms of both signs and
    # of the variances' size: absolute 1e-9 there), and on the triangle LAPACK factors (the
    # matrices go to it as Fortran views of their transposes, no copy: 6e-11 relative on the sum
    # of squared NEES, whose 2x2 inverses amplify the variances' rounding).
    tol = dict(rtol=1e-10, atol=1e-9) if case == "fleet-scope" else dict(rtol=1e-12, atol=1e-12)
    for var, (s, s2) in REFERENCE[case].items():
        assert_allclose(got[var], (s, s2), **tol, err_msg=f"{case} {var}")


def test_estimators_in_blocks_give_the_numbers_of_one_batch(monkeypatch):
    import platoon.simulate as S

    cfg = load_scenario("metro", overrides={"airspace.platoons": 30, "duration_s": 3.0})
    one = simulate(cfg).dataset
    monkeypatch.setattr(S, "ESTIMATOR_BLOCK", 4)  # 30 platoons in 8 blocks
    blocks = simulate(cfg).dataset
    for name in ("x_true", "x_est", "variance_px", "nees_xy", "nis", "nis_dof", "gated_radar", "loglik"):
        assert_allclose(blocks[name].values, one[name].values, rtol=1e-12, atol=1e-12, err_msg=name)


def test_prediction_beside_the_truth_gives_the_same_numbers(monkeypatch):
    # Fleets predict on a second thread while the truth advances (Simulation._overlap): the
    # two stages share no state, so the records are those of the serial loop, bit for bit.
    import platoon.simulate as S

    cfg = load_scenario("metro", overrides={"airspace.platoons": 12, "duration_s": 3.0})
    monkeypatch.setattr(S, "OVERLAP_MIN_SLOTS", 10**9)
    serial = simulate(cfg).dataset
    monkeypatch.setattr(S, "OVERLAP_MIN_SLOTS", 1)
    monkeypatch.setattr(S, "_cores", lambda: 2)
    import threading

    threads, predict = set(), S.Simulation.predict

    def spy(self, u):
        threads.add(threading.current_thread().name)
        return predict(self, u)

    monkeypatch.setattr(S.Simulation, "predict", spy)
    overlapped = simulate(cfg).dataset
    assert threads and all(t.startswith("platoon-predict") for t in threads)
    for name in ("x_true", "x_est", "variance_px", "nees_xy", "nis", "loglik"):
        np.testing.assert_array_equal(overlapped[name].values, serial[name].values, err_msg=name)


def test_prediction_chunks_shared_with_the_main_thread(monkeypatch):
    # The fleet's invariant prediction in chunks taken from a counter by its own thread and by
    # the main thread once the truth and the measurements are done: the serial numbers.
    import threading

    import platoon.deferred as D
    import platoon.simulate as S

    monkeypatch.setattr(D, "CHUNK_ROWS", 8)
    monkeypatch.setattr(D, "KERNEL_MIN_SIZE", 1)  # the fleet path at 12 platoons
    cfg = load_scenario("metro", overrides={"airspace.platoons": 12, "duration_s": 3.0})
    monkeypatch.setattr(S, "OVERLAP_MIN_SLOTS", 10**9)
    serial = simulate(cfg).dataset
    monkeypatch.setattr(S, "OVERLAP_MIN_SLOTS", 1)
    monkeypatch.setattr(S, "_cores", lambda: 2)
    ran = {}
    chunk_plans = D.DeferredEKF._shared_chunks

    def counted(self, w, m, chunk):
        def spy(*a):
            name = threading.current_thread().name
            ran[name] = ran.get(name, 0) + 1
            if name.startswith("platoon-predict"):
                threading.Event().wait(0.001)  # leave chunks to the main thread
            return chunk(*a)
        return chunk_plans(self, w, m, spy)

    monkeypatch.setattr(D.DeferredEKF, "_shared_chunks", counted)
    shared = simulate(cfg).dataset
    assert ran.get("MainThread", 0) > 0 and any(k.startswith("platoon-predict") for k in ran)
    for name in ("x_true", "x_est", "variance_px", "nees_xy", "nis", "loglik"):
        np.testing.assert_array_equal(shared[name].values, serial[name].values, err_msg=name)
