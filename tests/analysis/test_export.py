"""Export of the generated functions: folder layout, manifest, key, reuse, atomicity, traps."""
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis import export as ex
from analysis.files import sha256_file
from analysis.models import MODELS, build_casadi

ROOT = Path(__file__).resolve().parents[2]
HAS_CC = ex.find_compiler() is not None
needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler on PATH")


def _env(cache):
    env = dict(os.environ, PLATOON_CACHE_DIR=str(cache))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """One export (compiled when a compiler exists) shared by this module."""
    root = tmp_path_factory.mktemp("cache")
    return ex.export_functions(cache_dir=root)


def _random_inputs(f, rng):
    return [rng.normal(size=f.size1_in(i)) for i in range(f.n_in())]


def test_function_names_cover_every_model_and_jacobian():
    names = ex.function_names()
    assert len(names) == 2 * len(MODELS)
    for name in MODELS:
        assert name in names and name + "_jacobian" in names


def test_expected_signatures_match_build_casadi():
    sig = ex.expected_signatures()
    for name in MODELS:
        for jac in (False, True):
            f = build_casadi(name, jacobian=jac)
            s = sig[f.name()]
            assert [n for n, _ in s["inputs"]] == list(f.name_in())
            assert [n for n, _ in s["outputs"]] == list(f.name_out())
            assert [tuple(sh) for _, sh in s["outputs"]] == [f.size_out(i) for i in range(f.n_out())]


def test_radar_takes_observer_then_observed():
    sig = ex.expected_signatures()
    assert [n for n, _ in sig["radar"]["inputs"]] == ["x_i", "x_j"]
    assert [n for n, _ in sig["radar_jacobian"]["outputs"]] == ["dy_dx_i", "dy_dx_j"]


def test_built_functions_are_dense_and_equal_to_models(rng):
    fns = ex.build_functions()
    for name, f in fns.items():
        ref = build_casadi(name.removesuffix("_jacobian"), jacobian=name.endswith("_jacobian"))
        for i in range(f.n_out()):
            assert f.sparsity_out(i).is_dense()
        args = _random_inputs(f, rng)
        for got, want in zip(f.call(args), ref.call(args)):
            assert_allclose(np.asarray(got), np.asarray(ca.densify(want)), rtol=1e-14, atol=1e-14)


def test_folder_layout_and_manifest(exported):
    folder, manifest = exported.folder, exported.manifest
    assert folder.is_absolute()
    assert folder == ex.folder_for(exported.key, folder.parent.parent)
    assert folder.name == exported.key[:16]
    on_disk = json.loads((folder / ex.MANIFEST_NAME).read_text())
    assert on_disk == manifest
    assert manifest["key"] == exported.key == ex.compute_key()
    assert manifest["casadi_version"] == ca.__version__
    assert manifest["casadi_real"] == "double"
    assert manifest["format_version"] == ex.FORMAT_VERSION
    names = [f["name"] for f in manifest["functions"]]
    assert names == list(ex.function_names())
    sig = ex.expected_signatures()
    for entry in manifest["functions"]:
        assert {"inputs": entry["inputs"], "outputs": entry["outputs"]} == sig[entry["name"]]
        assert (folder / entry["file"]).is_file()
    for name in (ex.C_SOURCE, ex.C_HEADER, ex.BATCH_SOURCE):
        assert name in manifest["files"]
    for name, digest in manifest["files"].items():
        assert sha256_file(folder / name) == digest
    assert manifest["compiled"] is HAS_CC
    assert (folder / ex.LIBRARY_NAME).is_file() is HAS_CC
    assert not list(folder.parent.glob(".tmp-*"))


def test_header_records_double(exported):
    header = (exported.folder / ex.C_HEADER).read_text()
    assert "#define casadi_real double" in header
    assert "#define casadi_real float" not in header


def test_float_is_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="casadi_real must be 'double'"):
        ex.export_functions(cache_dir=tmp_path, casadi_real="float")
    assert not (tmp_path / "generated").exists()


@pytest.mark.parametrize(
    "kwargs, exc",
    [({"compile": "yes"}, TypeError), ({"force": 1}, TypeError), ({"out": 3}, TypeError)],
)
def test_bad_arguments(tmp_path, kwargs, exc):
    with pytest.raises(exc):
        ex.export_functions(cache_dir=tmp_path, **kwargs)
    assert not (tmp_path / "generated").exists()


def test_serialized_functions_round_trip(exported, rng):
    fns = ex.build_functions()
    for entry in exported.manifest["functions"]:
        loaded = ca.Function.load(str(exported.folder / entry["file"]))
        assert loaded.name() == entry["name"]
        assert list(loaded.name_in()) == [n for n, _ in entry["inputs"]]
        args = _random_inputs(loaded, rng)
        for got, want in zip(loaded.call(args), fns[entry["name"]].call(args)):
            assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12, atol=1e-12)


def test_unchanged_model_reuses_folder(exported):
    before = (exported.folder / ex.MANIFEST_NAME).stat().st_mtime_ns
    again = ex.export_functions(cache_dir=exported.folder.parent.parent)
    assert again.created is False
    assert again.folder == exported.folder
    assert (exported.folder / ex.MANIFEST_NAME).stat().st_mtime_ns == before
    assert again.manifest == exported.manifest


def test_key_depends_on_every_input(tmp_path):
    models = tmp_path / "models.py"
    gen = tmp_path / "export.py"
    models.write_bytes((ROOT / "analysis" / "models.py").read_bytes())
    gen.write_bytes((ROOT / "analysis" / "export.py").read_bytes())
    base = ex.compute_key([models, gen])
    assert base == ex.compute_key()
    assert ex.compute_key([models, gen], casadi_version="0.0.0") != base
    models.write_bytes(models.read_bytes() + b"\n# a comment is a change\n")
    assert ex.compute_key([models, gen]) != base
    models.write_bytes((ROOT / "analysis" / "models.py").read_bytes())
    gen.write_bytes(gen.read_bytes().replace(b"-O2", b"-O3"))
    assert ex.compute_key([models, gen]) != base


def test_out_writes_a_self_contained_copy(exported, tmp_path, rng):
    out = tmp_path / "take-away"
    res = ex.export_functions(out, cache_dir=exported.folder.parent.parent)
    assert res.out == out.resolve() and res.created is False
    assert json.loads((out / ex.MANIFEST_NAME).read_text()) == exported.manifest
    for name, digest in exported.manifest["files"].items():
        assert sha256_file(out / name) == digest
    f = ca.Function.load(str(out / "motion.casadi"))
    x, u = rng.normal(size=4), rng.normal(size=2)
    want = [u[0] * np.cos(x[3]), u[0] * np.sin(x[3]), 0.0, u[1]]
    assert_allclose(np.asarray(f(x, u)).ravel(), want, rtol=1e-13, atol=1e-13)


def test_losing_the_rename_race_discards_the_copy(tmp_path, monkeypatch):
    original = ex._generate

    def racing(tmp, key, compile, casadi_real="double", models=None):
        manifest = original(tmp, key, False, models=models)
        # Another writer finishes first: its complete folder appears at the final name.
        shutil.copytree(tmp, ex.folder_for(key, tmp_path))
        return manifest

    monkeypatch.setattr(ex, "_generate", racing)
    res = ex.export_functions(cache_dir=tmp_path, compile=False)
    assert res.created is False
    assert res.folder.is_dir() and res.manifest["key"] == res.key
    assert sorted(p.name for p in (tmp_path / "generated").iterdir()) == [res.key[:16]]


def _two_processes(cache, cwd, printed):
    """Run export_functions(compile=False) in two processes at once; their stdout lines."""
    code = textwrap.dedent(
        f"""
        from analysis.export import export_functions
        r = export_functions(compile=False)
        print({printed})
        """
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=_env(cache), cwd=cwd,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=180) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    return outs


def test_two_concurrent_writers(tmp_path):
    outs = _two_processes(tmp_path, tmp_path, "int(r.created), r.folder")
    created = [int(o[0].split()[0]) for o in outs]
    folders = {o[0].split()[1] for o in outs}
    assert len(folders) == 1 and sum(created) >= 1
    entries = list((tmp_path / "generated").iterdir())
    assert [p.name for p in entries] == [Path(folders.pop()).name]
    manifest = ex.read_manifest(entries[0])
    for name, digest in manifest["files"].items():
        assert sha256_file(entries[0] / name) == digest


def test_failed_compilation_falls_back_to_serialized(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", shutil.which("false") or "false")
    with pytest.warns(RuntimeWarning, match="serialized functions will be used"):
        res = ex.export_functions(cache_dir=tmp_path)
    assert res.compiled is False and "error" in res.manifest["build"]
    assert not (res.folder / ex.LIBRARY_NAME).exists()


def test_nothing_written_to_the_working_directory(tmp_path, monkeypatch):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    ex.export_functions(cache_dir=tmp_path / "cache", compile=False)
    assert list(work.iterdir()) == []


@needs_cc
def test_library_added_to_an_uncompiled_folder(tmp_path):
    first = ex.export_functions(cache_dir=tmp_path, compile=False)
    assert first.compiled is False
    second = ex.export_functions(cache_dir=tmp_path, compile=True)
    assert second.folder == first.folder and second.compiled
    assert sha256_file(second.folder / ex.LIBRARY_NAME) == second.manifest["files"][ex.LIBRARY_NAME]
    assert second.manifest["build"]["seconds"] > 0


@needs_cc
def test_external_needs_an_absolute_path(exported, tmp_path, monkeypatch, rng):
    x, u = rng.normal(size=4), rng.normal(size=2)
    want = np.asarray(ca.Function.load(str(exported.folder / "motion.casadi"))(x, u))
    monkeypatch.chdir(tmp_path)  # not the library's folder
    with pytest.raises(RuntimeError, match="Cannot load shared library"):
        ca.external("motion", ex.LIBRARY_NAME)
    rel = os.path.relpath(exported.folder, tmp_path)
    f = ex.load_external("motion", rel)  # a relative folder is resolved to an absolute path
    assert_allclose(np.asarray(f(x, u)), want, rtol=1e-13, atol=1e-13)


@needs_cc
def test_saved_external_stores_only_the_path(exported, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(exported.folder, copy)
    ext = ex.load_external("motion", copy)
    ext.save(str(tmp_path / "external.casadi"))
    (copy / ex.LIBRARY_NAME).rename(copy / "moved.so")
    code = textwrap.dedent(
        f"""
        import casadi
        try:
            casadi.Function.load({str(tmp_path / 'external.casadi')!r})
            print("external loaded")
        except RuntimeError:
            print("external lost")
        f = casadi.Function.load({str(copy / 'motion.casadi')!r})
        print(float(f([0, 0, 0, 0], [3, 0])[0]))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[:2] == ["external", "lost"]
    assert_allclose(float(lines[2]), 3.0, rtol=1e-15, atol=1e-15)


def test_import_is_light(tmp_path):
    code = "import sys, analysis.export; print('sympy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=_env(tmp_path), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def _damaged_copy(exported, tmp_path):
    root = tmp_path / "damaged-cache"
    shutil.copytree(exported.folder, ex.folder_for(exported.key, root))
    return root, ex.folder_for(exported.key, root)


@pytest.mark.parametrize("damage", ["truncate", "missing", "manifest"])
def test_damaged_folder_is_regenerated_and_never_copied(exported, tmp_path, damage):
    root, folder = _damaged_copy(exported, tmp_path)
    motion = folder / "motion.casadi"
    if damage == "truncate":
        motion.write_bytes(motion.read_bytes()[:200])
    elif damage == "missing":
        motion.unlink()
    else:
        (folder / ex.MANIFEST_NAME).write_text("{not json")
    out = tmp_path / "copy"
    res = ex.export_functions(out, cache_dir=root, compile=False)
    assert res.created is True and res.repaired and ex.verify_folder(folder) == []
    want = {"truncate": "motion.casadi does not match", "missing": "motion.casadi is missing",
            "manifest": "not valid JSON"}[damage]
    assert want in "; ".join(res.repaired)
    for name, digest in res.manifest["files"].items():
        assert sha256_file(out / name) == digest
    assert sha256_file(out / "motion.casadi") == exported.manifest["files"]["motion.casadi"]
    assert [p.name for p in folder.parent.iterdir()] == [folder.name]  # no temporaries left


def test_a_file_damaged_while_copying_is_not_copied(exported, tmp_path, monkeypatch):
    root, _ = _damaged_copy(exported, tmp_path)
    from analysis import files

    real = shutil.copyfile

    def damaging(src, dst, **kw):  # the source changes between the check and the copy
        real(src, dst, **kw)
        if Path(src).name == "radar.casadi":
            Path(dst).write_bytes(b"truncated")
        return dst

    monkeypatch.setattr(files.shutil, "copyfile", damaging)
    out = tmp_path / "copy"
    with pytest.raises(ValueError, match="radar.casadi has sha256"):
        ex.export_functions(out, cache_dir=root, compile=False)
    assert not (out / "radar.casadi").exists()
    assert not [p for p in out.iterdir() if ".tmp-" in p.name]


@pytest.mark.parametrize("make, expect", [
    (lambda p: p.write_text("x"), "is an existing file"),
    (lambda p: (p.mkdir(), (p / "notes.txt").write_text("mine")), "notes.txt"),
])
def test_bad_out_is_refused_before_any_work(tmp_path, monkeypatch, make, expect):
    out = tmp_path / "out"
    make(out)
    monkeypatch.setattr(ex, "_generate", lambda *a, **k: pytest.fail("generated before the check"))
    with pytest.raises(ValueError, match=expect):
        ex.export_functions(out, cache_dir=tmp_path / "cache", compile=False)
    assert not (tmp_path / "cache").exists()


def test_out_replaces_an_earlier_export(exported, tmp_path):
    out = tmp_path / "copy"
    root = exported.folder.parent.parent
    ex.export_functions(out, cache_dir=root)
    (out / "stale.casadi").write_text("an older export's function")
    ex.export_functions(out, cache_dir=root)
    names = {p.name for p in out.iterdir()} - {".platoon-out.json"}
    assert names == set(exported.manifest["files"]) | {ex.MANIFEST_NAME}


def test_two_processes_race_on_a_damaged_folder(exported, tmp_path):
    root, folder = _damaged_copy(exported, tmp_path)
    (folder / "motion_jacobian.casadi").write_bytes(b"")
    outs = _two_processes(root, tmp_path, "len(r.repaired)")
    assert sorted(int(o[0]) > 0 for o in outs) == [False, True]  # repaired once, under the lock
    assert ex.verify_folder(folder) == []
    assert [p.name for p in folder.parent.iterdir()] == [folder.name]


def test_read_only_cache_reuses_a_sound_folder_and_explains_a_damaged_one(exported, tmp_path,
                                                                          monkeypatch, capsys):
    # Root writes through permission bits: the read-only cache is simulated by making every
    # creation in it raise EROFS, as a read-only file system does.
    import errno

    from platoon.cli import main

    root, folder = _damaged_copy(exported, tmp_path)

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(root))

    real_mkdir = ex.Path.mkdir

    def mkdir(self, *args, **kwargs):  # an existing folder is fine, as on a read-only mount
        if not self.is_dir():
            read_only()
        real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(ex.Path, "mkdir", mkdir)
    monkeypatch.setattr(ex.tempfile, "mkdtemp", read_only)
    monkeypatch.setenv("PLATOON_CACHE_DIR", str(root))
    res = ex.export_functions(cache_dir=root, compile=False)
    assert res.created is False and res.repaired == ()
    (folder / "gps.casadi").write_bytes(b"")
    assert main(["export", "--no-compile"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("platoon: error: cannot write the generated-code cache (Read-only")
    assert "PLATOON_CACHE_DIR" in err and "\n" not in err
