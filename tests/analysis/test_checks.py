"""analysis.checks.check_seed: the one seed range, 0 .. 2**64 - 1."""
import numpy as np
import pytest

from analysis.checks import SEED_MAX, check_seed


def test_range_ends_and_numpy_integers():
    assert check_seed(0) == 0 and check_seed(SEED_MAX) == 2**64 - 1
    assert check_seed(np.uint64(SEED_MAX)) == SEED_MAX
    np.random.default_rng(check_seed(np.int64(5)))  # what a seed is for


@pytest.mark.parametrize("bad", [-1, 2**64, True, 1.0, "3", None])
def test_everything_else_is_one_line(bad):
    with pytest.raises(ValueError, match=r"--seed must be an integer from 0 to 2\*\*64 - 1") as err:
        check_seed(bad, "--seed")
    assert "\n" not in str(err.value)


def test_parameter_checks_have_one_home():
    # analysis.relative re-exports the physical-parameter check; both names are one object.
    import analysis.relative as relative
    from analysis.checks import PARAMETER_RANGES, check_parameter

    assert relative.check_parameter is check_parameter and relative.PARAMETER_RANGES is PARAMETER_RANGES
    assert check_parameter("v", np.float32(30.0)) == 30.0
    lo, hi, _ = PARAMETER_RANGES["r_d"]
    assert check_parameter("r_d", lo) == lo and check_parameter("r_d", hi) == hi
    with pytest.raises(ValueError, match=r"grid\['v'\] must be finite and in \[1e-06, 1e\+06\] m/s, got inf"):
        check_parameter("v", [30.0, np.inf], array=True, label="grid['v']")
    with pytest.raises(TypeError, match="k_target must be a real number"):
        check_parameter("k_target", True)


@pytest.mark.parametrize("value, positive, exc, match", [
    (0.0, True, ValueError, r"t_final must be finite and > 0 \(s\), got 0.0"),
    (-1.0, True, ValueError, "> 0"),
    (float("nan"), False, ValueError, r"t_final must be finite \(s\), got nan"),
    (True, False, TypeError, "real number"),
    ("2", False, TypeError, "real number"),
])
def test_check_real_refuses_in_one_line(value, positive, exc, match):
    from analysis.checks import check_real

    with pytest.raises(exc, match=match) as err:
        check_real("t_final", value, "s", positive=positive)
    assert "\n" not in str(err.value)
    assert check_real("t_final", -2, "s") == -2.0 and isinstance(check_real("x", np.int64(3)), float)
