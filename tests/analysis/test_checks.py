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
