"""The ``beyond`` section of ``platoon reproduce`` (quick mode): every claim checked, figures written."""
from platoon.claims.beyond import section


def test_beyond_quick(tmp_path):
    claims = section(tmp_path, quick=True)
    assert [c.where for c in claims] == ["beyond: string stability", "beyond: string stability (time domain)",
                                         "beyond: stochastic robustness", "beyond: delay margin"]
    assert all(c.verdict == "reproduced" for c in claims), [(c.where, c.toolkit) for c in claims]
    for c in claims:
        assert (tmp_path / c.figure).stat().st_size > 0 and c.quantity
    assert claims[1].values["max_relative_error"] < 0.02
