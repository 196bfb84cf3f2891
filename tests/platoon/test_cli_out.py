"""Every command's ``--out``, and seeds, are checked before any work: one line, exit status 2.

The computing function of each command is replaced by one that fails the test, so a check that
came after the work would show. Tests run as root, which writes through permission bits: "not
writable" is simulated by monkeypatching ``os.access`` in :mod:`analysis.files`, a read-only file
system by making its probe file raise ``EROFS``; a path below a file is real.
"""
import errno

import pytest

from analysis import files
from platoon.cli import main

SPEC = 'base = "figure8"\nseeds = [1]\n[grid]\n"sensors.gps_interval_s" = [1.0, 2.0]\n'


def _no_work(*args, **kwargs):
    raise AssertionError("the command started its work before checking --out")


@pytest.fixture
def no_work(monkeypatch):
    import analysis.export
    import analysis.portrait
    import analysis.stability
    import platoon.reproduce
    import platoon.simulate
    import platoon.sweep

    for module, name in ((analysis.stability, "stability_map"),
                         (analysis.portrait, "find_phase_portrait"),
                         (platoon.simulate, "simulate"), (analysis.export, "_generate"),
                         (platoon.sweep, "_run_cases"), (platoon.reproduce, "_load")):
        monkeypatch.setattr(module, name, _no_work)


def _argv(command, out, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    return {
        "map": ["analyze", "map", "--nx", "3", "--ny", "3", "--out", str(out)],
        "portrait": ["analyze", "portrait", "--out", str(out)],
        "portrait-png": ["analyze", "portrait", "--out", str(out) + ".png"],
        "simulate": ["simulate", "figure8", "--out", str(out), "--quiet"],
        "export": ["export", "--no-compile", "--out", str(out)],
        "sweep": ["sweep", str(spec), "--out", str(out) + ".nc", "--no-progress"],
        "reproduce": ["reproduce", "--quick", "--section", "stability", "--out", str(out)],
    }[command]


COMMANDS = ("map", "portrait", "portrait-png", "simulate", "export", "sweep", "reproduce")


def _one_line(capsys, *words):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("platoon: error: --out"), err
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.mark.parametrize("command", COMMANDS)
def test_out_below_a_file(command, tmp_path, capsys, no_work, monkeypatch):
    monkeypatch.setenv("PLATOON_CACHE_DIR", str(tmp_path / "cache"))
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    assert main(_argv(command, blocker / "out", tmp_path)) == 2
    _one_line(capsys, "is a file, not a folder")
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("command", ("map", "portrait", "simulate", "export", "reproduce"))
def test_out_is_an_existing_file(command, tmp_path, capsys, no_work):
    out = tmp_path / "out"
    out.write_text("x")
    assert main(_argv(command, out, tmp_path)) == 2
    _one_line(capsys, "is an existing file")
    assert out.read_text() == "x"


@pytest.mark.parametrize("command", ("portrait-png", "sweep"))
def test_a_folder_where_a_file_is_expected(command, tmp_path, capsys, no_work):
    argv = _argv(command, tmp_path / "out", tmp_path)
    (tmp_path / argv[argv.index("--out") + 1]).mkdir()
    assert main(argv) == 2
    _one_line(capsys, "is a folder; give a file name")


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("how", ["not writable", "read-only file system"])
def test_unwritable_out(command, how, tmp_path, capsys, no_work, monkeypatch):
    if how == "not writable":
        monkeypatch.setattr(files.os, "access", lambda p, mode: False)
    else:
        def read_only(*args, **kwargs):
            raise OSError(errno.EROFS, "Read-only file system")

        monkeypatch.setattr(files.tempfile, "mkstemp", read_only)
    assert main(_argv(command, tmp_path / "out", tmp_path)) == 2
    _one_line(capsys, how)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ("simulate", "export", "reproduce"))
def test_a_folder_of_another_run_is_refused(command, tmp_path, capsys, no_work):
    out = tmp_path / "out"
    out.mkdir()
    (out / "result.nc").write_text("someone else's")
    (out / "notes.txt").write_text("mine")
    assert main(_argv(command, out, tmp_path)) == 2
    _one_line(capsys, "already holds", "choose another folder or empty it")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "result.nc"]


def test_a_simulate_folder_is_not_reused_by_reproduce(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    files.check_output_dir(out, owned=("*",), command="platoon simulate")
    (out / "result.nc").write_text("a simulate run")
    assert main(_argv("reproduce", out, tmp_path)) == 2
    _one_line(capsys, "holds the outputs of `platoon simulate`")


def test_rerun_of_simulate_replaces_its_own_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["simulate", "figure8", "--set", "duration_s=2", "--set", "platoons.agents=2",
            "--no-plots", "--quiet", "--out", str(out)]
    assert main(argv) == 0
    (out / "separation.png").write_text("a plot of the earlier run")
    assert main(argv + ["--seed", "5"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [files.MARKER_NAME, "result.nc", "scenario.toml", "summary.json"]


@pytest.mark.parametrize("seed", ["18446744073709551616", "-1"])
def test_cli_seed_out_of_range(seed, tmp_path, capsys, no_work):
    out = tmp_path / "out"
    assert main(["simulate", "figure8", "--seed", seed, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"platoon: error: --seed must be an integer from 0 to 2**64 - 1 = "
                   f"18446744073709551615, got {int(seed)}")
    assert not out.exists()


def test_largest_seed_runs_and_nothing_temporary_is_left(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["simulate", "figure8", "--set", "duration_s=1", "--set", "platoons.agents=2",
            "--no-plots", "--quiet", "--json", "--out", str(out)]
    assert main(argv + ["--seed", str(2**64 - 1)]) == 0
    assert '"seed": 18446744073709551615' in capsys.readouterr().out
    assert main(argv + ["--set", f"seed={2**64}"]) == 2
    assert "key 'seed'" in capsys.readouterr().err
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]
