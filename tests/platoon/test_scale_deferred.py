"""The deferred covariance prediction equals the per-step prediction (same discrete model)."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.deferred import DeferredEKF
from platoon.ekf import CentralizedEKF
from platoon.loader import load_functions
from platoon.sensors import SensorNoise, simulate_measurements


def _pair(rng, kind, prediction):
    B, n = 3, 4
    x0 = np.zeros((B, n, 4))
    x0[..., 0] = -50.0 * np.arange(n)
    x0[..., 1] = rng.normal(0.0, 5.0, (B, n))
    x0[..., 2] = 300.0
    x0[..., 3] = rng.normal(0.0, 0.3, (B, n))
    active = np.ones((B, n), bool)
    active[2, 3] = False
    std = np.array([1.0, 1.5, 0.8, 0.02])
    P0 = np.broadcast_to(np.diag(std**2), (B, n, 4, 4)).copy()
    kw = dict(q_v=0.25, q_omega=4.2e-5, noise=SensorNoise(), active=active, functions=load_functions(),
              kind=kind, prediction=prediction, gate_probability="off")
    return CentralizedEKF(x0, P0, **kw), DeferredEKF(x0, P0, **kw), active


@pytest.mark.parametrize("kind", ["ekf", "oc-ekf", "invariant"])
@pytest.mark.parametrize("prediction", ["exact", "euler"])
def test_composed_transitions_equal_per_step_prediction(rng, kind, prediction):
    ref, fast, active = _pair(rng, kind, prediction)
    u = np.stack([np.full((3, 4), 30.0), rng.normal(0.0, 0.05, (3, 4))], axis=-1)
    for _ in range(3):
        for _ in range(10):  # ten 0.1 s steps of 3 substeps between two updates
            ref.predict(u, 0.1, 3)
            fast.predict(u, 0.1, 3)
        if prediction == "exact":
            assert fast.pending_substeps == 30
        assert_allclose(fast.x, ref.x, rtol=1e-13, atol=1e-12)
        assert_allclose(fast.P, ref.P, rtol=1e-10, atol=1e-12)
        assert fast.pending_substeps == 0
        # The same update on both (measurements at the truth = the reference estimate).
        seed = int(rng.integers(1 << 30))
        meas = [simulate_measurements(ref.x, active, SensorNoise(), np.random.default_rng(seed),
                                      gps_mask=np.eye(3, 4, dtype=bool) & active, altimeter=True)
                for _ in range(2)]
        info_ref, info_fast = ref.update(meas[0]), fast.update(meas[1])
        assert_allclose(info_fast.nis, info_ref.nis, rtol=1e-9, atol=1e-9)
        assert_allclose(fast.xy_covariance(), ref.xy_covariance(), rtol=1e-10, atol=1e-12)


def test_read_every_step_is_bit_identical(rng):
    ref, fast, _ = _pair(rng, "invariant", "exact")
    u = np.stack([np.full((3, 4), 30.0), np.full((3, 4), 0.02)], axis=-1)
    for _ in range(5):
        ref.predict(u, 0.1, 1)
        fast.predict(u, 0.1, 1)
        np.testing.assert_array_equal(fast.xy_covariance(), ref.xy_covariance())
