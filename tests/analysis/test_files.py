"""analysis.files: atomic writes leave nothing half-written, one hash, the output-path check.

Tests run as root, and root writes through permission bits: a folder that is "not writable" is
simulated by monkeypatching ``os.access`` and a read-only file system by making the probe file
raise ``EROFS`` (what the kernel raises there); a path below a file is real.
"""
import errno
import hashlib
import json

import pytest

from analysis import files
from analysis.files import (
    MARKER_NAME,
    OutputPathError,
    atomic_path,
    check_output_dir,
    copy_atomic,
    sha256_file,
    write_json_atomic,
    write_text_atomic,
)


def _leftovers(folder):
    return [p.name for p in folder.iterdir() if files.is_temporary(p.name)]


def test_atomic_write_replaces_and_a_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "result.nc"
    write_text_atomic(target, "first")
    with pytest.raises(RuntimeError, match="writer died"):
        with atomic_path(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".nc" and tmp.name.startswith(".")
            tmp.write_text("half of the sec")
            raise RuntimeError("writer died")
    assert target.read_text() == "first" and _leftovers(tmp_path) == []
    write_text_atomic(target, "second")
    assert target.read_text() == "second" and sorted(p.name for p in tmp_path.iterdir()) == ["result.nc"]


def test_a_writer_that_writes_nothing_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing was written"):
        with atomic_path(tmp_path / "x.json"):
            pass
    assert list(tmp_path.iterdir()) == []


def test_json_that_cannot_be_serialized_leaves_nothing(tmp_path):
    with pytest.raises(TypeError):
        write_json_atomic(tmp_path / "summary.json", {"a": object()})
    assert list(tmp_path.iterdir()) == []
    write_json_atomic(tmp_path / "summary.json", {"a": 1.5}, indent=None)
    assert json.loads((tmp_path / "summary.json").read_text()) == {"a": 1.5}


def test_sha256_equals_hashlib_of_the_bytes(tmp_path, rng):
    data = rng.integers(0, 256, size=3 * (1 << 20) + 17, dtype="uint8").tobytes()  # > 1 chunk
    (tmp_path / "f").write_bytes(data)
    assert sha256_file(tmp_path / "f") == hashlib.sha256(data).hexdigest()


def test_copy_checks_the_hash(tmp_path):
    (tmp_path / "src").write_bytes(b"payload")
    good = hashlib.sha256(b"payload").hexdigest()
    copy_atomic(tmp_path / "src", tmp_path / "dst", sha256=good)
    assert (tmp_path / "dst").read_bytes() == b"payload"
    with pytest.raises(ValueError, match="has sha256"):
        copy_atomic(tmp_path / "src", tmp_path / "other", sha256="0" * 64)
    assert not (tmp_path / "other").exists() and _leftovers(tmp_path) == []


@pytest.mark.parametrize("kind", ["folder", "file"])
def test_bad_output_paths_are_one_line(tmp_path, monkeypatch, kind):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    with pytest.raises(OutputPathError, match="is a file, not a folder"):
        check_output_dir(a_file / "below" / "out.nc", kind=kind)
    if kind == "folder":
        with pytest.raises(OutputPathError, match="is an existing file; give a folder"):
            check_output_dir(a_file)
    else:
        with pytest.raises(OutputPathError, match="is a folder; give a file name"):
            check_output_dir(tmp_path, kind="file")
    real_access = files.os.access
    monkeypatch.setattr(files.os, "access", lambda p, mode: False)
    with pytest.raises(OutputPathError, match="is not writable"):
        check_output_dir(tmp_path / "new", kind=kind)
    monkeypatch.setattr(files.os, "access", real_access)

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(files.tempfile, "mkstemp", read_only)
    with pytest.raises(OutputPathError, match="read-only file system") as err:
        check_output_dir(tmp_path / "new" / "deeper", kind=kind)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "new").exists()


def test_a_file_output_creates_nothing(tmp_path):
    path = check_output_dir(tmp_path / "a" / "b" / "r.nc", kind="file", what="--out")
    assert path == tmp_path / "a" / "b" / "r.nc" and not (tmp_path / "a").exists()


def test_collection_folder_keeps_other_files(tmp_path):
    (tmp_path / "stability_map_v_r_d.nc").write_text("another map")
    assert check_output_dir(tmp_path) == tmp_path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stability_map_v_r_d.nc"]


def test_run_folder_never_mixes_two_runs(tmp_path):
    out = tmp_path / "run"
    owned = ("result.nc", "*.png")
    check_output_dir(out, owned=owned, command="platoon simulate")
    assert json.loads((out / MARKER_NAME).read_text()) == {"command": "platoon simulate"}
    for name in ("result.nc", "separation.png", ".result.tmp-1-ab.nc"):
        (out / name).write_text("earlier run")
    check_output_dir(out, owned=owned, command="platoon simulate")  # the same command again
    assert sorted(p.name for p in out.iterdir()) == [MARKER_NAME]

    (out / "result.nc").write_text("earlier run")
    with pytest.raises(OutputPathError, match="holds the outputs of `platoon simulate`"):
        check_output_dir(out, owned=("*",), command="platoon reproduce")
    (out / "notes.txt").write_text("the user's")
    with pytest.raises(OutputPathError, match=r"notes\.txt.*choose another folder or empty it"):
        check_output_dir(out, owned=owned, command="platoon simulate")
    assert (out / "notes.txt").exists() and (out / "result.nc").exists()  # nothing removed

    unmarked = tmp_path / "unmarked"
    unmarked.mkdir()
    (unmarked / "result.nc").write_text("no marker: not known to be a run")
    with pytest.raises(OutputPathError, match="not recorded as the outputs"):
        check_output_dir(unmarked, owned=owned, command="platoon simulate")


def test_bad_arguments():
    with pytest.raises(TypeError, match="must be a path"):
        check_output_dir(3)
    with pytest.raises(ValueError, match="kind"):
        check_output_dir(".", kind="link")
    with pytest.raises(OutputPathError, match="must not be empty"):
        check_output_dir("")


def test_save_figure_atomic_png_and_a_failing_savefig_leaves_nothing(tmp_path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    fig.subplots().plot([0, 1], [1, 0])
    png = files.save_figure_atomic(fig, tmp_path / "a.png", dpi=50)
    assert png == tmp_path / "a.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    class Broken:
        def savefig(self, path, **kw):
            open(path, "wb").write(b"half")
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        files.save_figure_atomic(Broken(), tmp_path / "a.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]
