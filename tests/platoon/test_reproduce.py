"""The main job's framework: claims table written after each section, failures recorded."""
import json

import pytest

from platoon import reproduce as rp


def _fake_sections(monkeypatch, sections):
    monkeypatch.setattr(rp, "SECTIONS", {name: name for name in sections})
    monkeypatch.setattr(rp, "_load", lambda spec: sections[spec])


def test_claims_written_and_failure_recorded(tmp_path, monkeypatch):
    seen = []

    def good(out_dir, *, quick):
        (out_dir / "fig.png").write_bytes(b"png")
        return [rp.Claim("Fig. 0", "a claim", "1 m", "1.0 m", "reproduced", figure="fig.png",
                         values={"x_m": 1.0})]

    def bad(out_dir, *, quick):
        # The table must already hold the first section's row when the second one fails.
        seen.append(json.loads((out_dir / "claims.json").read_text()))
        raise RuntimeError("boom")

    def after(out_dir, *, quick):
        return [rp.Claim("Fig. 2", "another", "2", "3", "not reproduced", quantity="q")]

    _fake_sections(monkeypatch, {"good": good, "bad": bad, "after": after})
    claims = rp.reproduce(tmp_path, quick=True, progress=False)
    assert [c.verdict for c in claims] == ["reproduced", "error", "not reproduced"]
    assert len(seen[0]["claims"]) == 1
    table = json.loads((tmp_path / "claims.json").read_text())
    assert table["meta"]["mode"] == "quick"
    assert set(table["meta"]["wall_time_s"]) == {"good", "bad", "after"}
    assert "boom" in table["claims"][1]["toolkit"]
    assert "RuntimeError" in table["claims"][1]["values"]["traceback"]
    md = (tmp_path / "claims.md").read_text()
    assert "| Fig. 0 |" in md and "**not reproduced**" in md and "[fig.png](fig.png)" in md


def test_unknown_section_and_bad_verdict():
    with pytest.raises(ValueError, match="unknown section"):
        rp.reproduce("/nonexistent", sections=["nope"])
    with pytest.raises(ValueError, match="verdict must be one of"):
        rp.Claim("w", "c", "p", "t", "maybe")


@pytest.mark.slow
def test_cli_reproduce_stability_section(tmp_path):
    from platoon.cli import main

    status = main(["reproduce", "--quick", "--section", "stability", "--out", str(tmp_path)])
    assert status == 0
    table = json.loads((tmp_path / "claims.json").read_text())
    where = [c["where"] for c in table["claims"]]
    assert any("Eq. 19" in w for w in where) and any("Fig. 11" in w for w in where)
    for c in table["claims"]:
        if c["figure"]:
            assert (tmp_path / c["figure"]).is_file()


def test_cli_traceback_flag_shows_the_error(capsys):
    from platoon.cli import main

    assert main(["analyze", "equilibrium", "--v", "-1", "--r-d", "50", "--omega-deg", "3"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    with pytest.raises(ValueError, match="--v must be"):
        main(["--traceback", "analyze", "equilibrium", "--v", "-1", "--r-d", "50", "--omega-deg", "3"])
