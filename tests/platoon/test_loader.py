"""The loader: round trip in a fresh process, cache hit and miss, fallbacks, integrity and repair."""
import ctypes
import json
import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis import export as ex
from analysis.files import sha256_file
from analysis.models import build_casadi
from platoon import loader
from platoon.loader import GeneratedCodeError, cache_info, clear_loaded, load_functions

ROOT = Path(__file__).resolve().parents[2]
HAS_CC = ex.find_compiler() is not None
needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler on PATH")
N = 9


def _env(cache, pythonpath=(ROOT,), **extra):
    env = dict(os.environ, PLATOON_CACHE_DIR=str(cache), **extra)
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in pythonpath)
    return env


def _run(code, env, cwd):
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, env=env, cwd=cwd, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A cache root with one export, compiled when a compiler exists."""
    root = tmp_path_factory.mktemp("cache")
    ex.export_functions(cache_dir=root)
    return root


@pytest.fixture(autouse=True)
def _forget_loaded():
    clear_loaded()
    yield
    clear_loaded()


def _reference(name, args):
    """Per-item evaluation of the in-memory symbolic function (the oracle)."""
    f = build_casadi(name.removesuffix("_jacobian"), jacobian=name.endswith("_jacobian"))
    n = max(a.shape[0] for a in args if a.ndim == 2)
    outs = [[] for _ in range(f.n_out())]
    for k in range(n):
        res = f.call([a[k] if a.ndim == 2 else a for a in args])
        for o, r in zip(outs, res):
            o.append(np.asarray(ca.densify(r)))
    return [np.stack(o)[..., 0] if f.size2_out(i) == 1 else np.stack(o) for i, o in enumerate(outs)]


def _inputs(rng, sizes, broadcast_last=True):
    args = [rng.normal(size=(N, s)) for s in sizes]
    # Keep ranges away from zero (radar, line of sight) and positive speeds and gains.
    args = [a + 3.0 for a in args]
    if broadcast_last and len(args) > 1:
        args[-1] = args[-1][0]
    return args


def test_round_trip_in_a_fresh_process(cache, tmp_path, rng):
    names = ex.function_names()
    sig = ex.expected_signatures()
    inputs = {}
    for name in names:
        sizes = [s[0] for _, s in sig[name]["inputs"]]
        for k, a in enumerate(_inputs(rng, sizes)):
            inputs[f"{name}:{k}"] = a
    np.savez(tmp_path / "in.npz", **inputs)
    code = f"""
        import numpy as np
        from platoon.loader import load_functions
        data = np.load({str(tmp_path / 'in.npz')!r})
        out = {{}}
        for source in ("auto", "serialized"):
            fns = load_functions(source=source)
            out[source] = fns.source
            for name, f in fns.items():
                args = [data[f"{{name}}:{{k}}"] for k in range(len(f.input_sizes))]
                for k, r in enumerate(f(*args)):
                    out[f"{{fns.source}}|{{name}}|{{k}}"] = r
        np.savez({str(tmp_path / 'out.npz')!r}, **{{k: np.asarray(v) for k, v in out.items()}})
    """
    _run(code, _env(cache), tmp_path)
    res = np.load(tmp_path / "out.npz")
    sources = {str(res["auto"]), str(res["serialized"])}
    assert sources == ({"compiled", "serialized"} if HAS_CC else {"serialized"})
    for name in names:
        args = [inputs[f"{name}:{k}"] for k in range(len(sig[name]["inputs"]))]
        want = _reference(name, args)
        for source in sources:
            for k, w in enumerate(want):
                got = res[f"{source}|{name}|{k}"]
                assert got.shape == w.shape, (source, name, k)
                assert_allclose(got, w, rtol=1e-12, atol=1e-12, err_msg=f"{source} {name} {k}")


def test_loader_does_not_import_sympy(cache, tmp_path):
    code = """
        import sys
        from platoon.loader import load_functions
        load_functions().motion([0.0, 0.0, 0.0, 0.0], [1.0, 0.0])
        print(','.join(m for m in ('sympy', 'matplotlib') if m in sys.modules))
    """
    assert _run(code, _env(cache), tmp_path).strip() == ""


def test_cache_hit_in_process_and_across_processes(cache, tmp_path):
    fns = load_functions(cache_dir=cache)
    assert load_functions(cache_dir=cache) is fns
    sub = load_functions(["motion", "radar_jacobian"], cache_dir=cache)
    assert sorted(sub) == ["motion", "radar_jacobian"] and sub.motion is fns.motion
    assert sub.key == fns.key and sub.source == fns.source and sub.folder == fns.folder
    info = cache_info(cache)
    assert info.exists and info.folder == fns.folder and info.loaded_source == fns.source
    manifest = fns.folder / ex.MANIFEST_NAME
    stamp = manifest.stat().st_mtime_ns
    code = "from platoon.loader import load_functions, cache_info; f = load_functions(); print(f.key, f.folder)"
    key, folder = _run(code, _env(cache), tmp_path).split()
    assert key == fns.key and Path(folder) == fns.folder
    assert manifest.stat().st_mtime_ns == stamp
    assert [p.name for p in (cache / "generated").iterdir()] == [fns.folder.name]


def test_model_change_builds_a_new_folder(cache, tmp_path, rng):
    # A copy of the analysis package with Eq. 4 altered: the key must change, a new folder must
    # be generated and used, and the old one must stay as it was.
    copy = tmp_path / "src"
    shutil.copytree(ROOT / "analysis", copy / "analysis",
                    ignore=shutil.ignore_patterns("__pycache__"))
    models = copy / "analysis" / "models.py"
    text = models.read_text()
    old = "return [[v * ops.cos(psi), v * ops.sin(psi), 0 * v, omega]]"
    assert old in text
    models.write_text(text.replace(old, "return [[2 * v * ops.cos(psi), v * ops.sin(psi), 0 * v, omega]]"))
    original = load_functions(cache_dir=cache)
    before = {p.name for p in (cache / "generated").iterdir()}
    code = """
        import analysis
        from platoon.loader import load_functions
        f = load_functions()
        (xdot,) = f.motion([0.0, 0.0, 0.0, 0.5], [3.0, 0.0])
        print(analysis.__file__, f.key, f.folder, f.source, xdot[0, 0])
    """
    path, key, folder, source, xdot0 = _run(code, _env(cache, (copy, ROOT)), tmp_path).split()
    assert Path(path).is_relative_to(copy)
    assert key != original.key and Path(folder) != original.folder
    assert {p.name for p in (cache / "generated").iterdir()} == before | {Path(folder).name}
    assert_allclose(float(xdot0), 2 * 3.0 * np.cos(0.5), rtol=1e-14, atol=1e-14)
    assert json.loads((original.folder / ex.MANIFEST_NAME).read_text())["key"] == original.key
    (xdot,) = original.motion([0.0, 0.0, 0.0, 0.5], [3.0, 0.0])
    assert_allclose(xdot[0, 0], 3.0 * np.cos(0.5), rtol=1e-14, atol=1e-14)


def test_fallback_with_no_compiler_on_path(tmp_path, rng):
    bare = tmp_path / "bin"
    bare.mkdir()  # PATH holds only an empty folder: no cc, gcc or clang
    env = _env(tmp_path / "fresh-cache", PATH=str(bare))
    env.pop("CC", None)
    x, u = rng.normal(size=(N, 4)), rng.normal(size=(N, 2))
    np.save(tmp_path / "x.npy", x)
    np.save(tmp_path / "u.npy", u)
    code = f"""
        import numpy as np
        from analysis.export import find_compiler
        from platoon.loader import load_functions, cache_info
        assert find_compiler() is None
        f = load_functions()
        (A,) = f.motion_jacobian(np.load({str(tmp_path / 'x.npy')!r}), np.load({str(tmp_path / 'u.npy')!r}))
        np.save({str(tmp_path / 'A.npy')!r}, A)
        print(f.source, cache_info().compiled)
    """
    assert _run(code, env, tmp_path).split() == ["serialized", "False"]
    assert_allclose(np.load(tmp_path / "A.npy"), _reference("motion_jacobian", [x, u])[0],
                    rtol=1e-12, atol=1e-12)


def _private_copy(cache, tmp_path):
    """A second cache root holding a copy of the exported folder (to be damaged)."""
    src = ex.folder_for(ex.compute_key(), cache)
    dst = ex.folder_for(ex.compute_key(), tmp_path / "damaged")
    shutil.copytree(src, dst)
    return dst


def _edit_manifest(folder, change):
    path = folder / ex.MANIFEST_NAME
    manifest = json.loads(path.read_text())
    change(manifest)
    path.write_text(json.dumps(manifest))


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.parametrize(
    "damage, expect",
    [
        (lambda f: _edit_manifest(f, lambda m: m.update(casadi_version="3.0.0")), "casadi_version"),
        (lambda f: _edit_manifest(f, lambda m: m.update(key="0" * 64)), "key"),
        (lambda f: _edit_manifest(f, lambda m: m["functions"][0]["inputs"][0].__setitem__(1, [5, 1])),
         "motion inputs"),
        (lambda f: _edit_manifest(f, lambda m: m["functions"].pop()), "functions missing"),
        (lambda f: _edit_manifest(f, lambda m: m.update(casadi_real="float")), "casadi_real"),
        (lambda f: _truncate(f / "motion.casadi"), "motion.casadi does not match the sha256"),
        (lambda f: (f / "radar.casadi").write_bytes(b"not a casadi function"), "radar.casadi"),
        (lambda f: (f / "gps_jacobian.casadi").unlink(), "gps_jacobian.casadi is missing"),
        (lambda f: (f / ex.MANIFEST_NAME).write_text('{"key": '), "not valid JSON"),
        (lambda f: (f / ex.MANIFEST_NAME).write_bytes(b"\xff\xfe\x00"), "not valid JSON"),
    ],
)
def test_damaged_folder_is_regenerated(cache, tmp_path, rng, damage, expect):
    folder = _private_copy(cache, tmp_path)
    damage(folder)
    assert ex.verify_folder(folder) != []
    with pytest.warns(RuntimeWarning, match=expect) as record:
        fns = load_functions(cache_dir=tmp_path / "damaged", source="serialized")
    assert any("was generated again" in str(w.message) for w in record)
    assert ex.verify_folder(folder) == [] and fns.folder == folder
    x, y = rng.normal(size=(N, 4)), rng.normal(size=(N, 4)) + 5.0
    for got, want in zip(fns.radar_jacobian(x, y), _reference("radar_jacobian", [x, y])):
        assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    u = rng.normal(size=(N, 2))
    assert_allclose(fns.motion(x, u)[0], _reference("motion", [x, u])[0], rtol=1e-12, atol=1e-12)
    leftovers = [p.name for p in folder.parent.iterdir() if p.name != folder.name]
    assert leftovers == []


def test_damaged_folder_that_cannot_be_rebuilt_fails_in_one_line(cache, tmp_path, monkeypatch):
    # Tests run as root, which writes through permission bits: a read-only cache is simulated
    # by making the export raise what a read-only file system raises (EROFS).
    import errno

    folder = _private_copy(cache, tmp_path)
    _truncate(folder / "motion.casadi")

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(ex, "export_functions", read_only)
    with pytest.raises(GeneratedCodeError) as err:
        load_functions(cache_dir=tmp_path / "damaged")
    msg = str(err.value)
    assert "\n" not in msg and str(folder) in msg and "motion.casadi" in msg
    assert "Read-only file system" in msg and "PLATOON_CACHE_DIR" in msg


def test_damaged_folder_cli_is_one_line(cache, tmp_path, monkeypatch, capsys):
    import errno

    from platoon.cli import main

    folder = _private_copy(cache, tmp_path)
    (folder / ex.MANIFEST_NAME).write_text("{")

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(ex, "export_functions", read_only)
    monkeypatch.setenv("PLATOON_CACHE_DIR", str(tmp_path / "damaged"))
    assert main(["simulate", "figure8", "--set", "duration_s=1", "--out", str(tmp_path / "o"),
                 "--no-plots", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("platoon: error: generated folder") and "\n" not in err


def test_two_processes_repair_a_damaged_folder_once(cache, tmp_path):
    folder = _private_copy(cache, tmp_path)
    _truncate(folder / "motion.casadi")
    (folder / "radar.casadi").unlink()
    code = """
        import sys
        import warnings
        import numpy as np
        warnings.simplefilter("always")
        with warnings.catch_warnings(record=True) as w:
            from platoon.loader import load_functions
            f = load_functions(source="serialized")
            (xdot,) = f.motion(np.array([0.0, 0.0, 0.0, 0.5]), np.array([3.0, 0.0]))
        assert "sympy" not in sys.modules  # the repair regenerates without SymPy
        print(sum("was generated again" in str(x.message) for x in w), float(xdot[0, 0]))
    """
    env = _env(tmp_path / "damaged")
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env, cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=180) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    repairs = [int(o[0].split()[0]) for o in outs]
    assert sum(repairs) == 1  # one process rebuilt it (under the lock), the other found it sound
    for o in outs:
        assert_allclose(float(o[0].split()[1]), 3.0 * np.cos(0.5), rtol=1e-14, atol=1e-14)
    assert ex.verify_folder(folder) == []
    assert [p.name for p in folder.parent.iterdir()] == [folder.name]


@needs_cc
def test_missing_library_is_rebuilt(cache, tmp_path, rng):
    folder = _private_copy(cache, tmp_path)
    (folder / ex.LIBRARY_NAME).unlink()
    with pytest.warns(RuntimeWarning, match="is missing"):
        fns = load_functions(cache_dir=tmp_path / "damaged")
    assert fns.source == "compiled" and ex.verify_folder(folder) == []
    x, y = rng.normal(size=(N, 4)), rng.normal(size=(N, 4)) + 5.0
    for got, want in zip(fns.radar_jacobian(x, y), _reference("radar_jacobian", [x, y])):
        assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@needs_cc
def test_sound_but_unloadable_library_falls_back_with_a_warning(cache, tmp_path, rng):
    folder = _private_copy(cache, tmp_path)
    (folder / ex.LIBRARY_NAME).write_bytes(b"\x7fELF garbage")
    _edit_manifest(folder, lambda m: m["files"].__setitem__(
        ex.LIBRARY_NAME, sha256_file(folder / ex.LIBRARY_NAME)))
    with pytest.warns(RuntimeWarning, match="cannot be loaded"):
        fns = load_functions(cache_dir=tmp_path / "damaged")
    assert fns.source == "serialized"
    x, u = rng.normal(size=(N, 4)), rng.normal(size=(N, 2))
    assert_allclose(fns.motion(x, u)[0], _reference("motion", [x, u])[0], rtol=1e-12, atol=1e-12)
    clear_loaded()
    with pytest.raises(GeneratedCodeError, match="cannot be loaded"):
        load_functions(cache_dir=tmp_path / "damaged", source="compiled")


@needs_cc
def test_float_library_is_detected(cache, tmp_path, rng):
    # The trap: the same sources compiled with casadi_real = float run without error and
    # return garbage when given float64 buffers. The loader must not use such a library.
    folder = _private_copy(cache, tmp_path)
    ex.compile_library(folder, extra_flags=("-Dcasadi_real=float",))
    x, u = rng.normal(size=(N, 4)), rng.normal(size=(N, 2))
    want = _reference("motion", [x, u])[0]
    lib = ctypes.CDLL(str(folder / ex.LIBRARY_NAME))
    assert lib.platoon_real_size() == 4
    garbage = np.zeros((N, 4))
    lib.motion_batch.argtypes = [ctypes.c_longlong] + [ctypes.c_void_p, ctypes.c_longlong] * 2 + [ctypes.c_void_p]
    lib.motion_batch(N, x.ctypes.data, 4, u.ctypes.data, 2, garbage.ctypes.data)
    assert not np.allclose(garbage, want, rtol=1e-6, atol=1e-6)
    _edit_manifest(folder, lambda m: m["files"].__setitem__(
        ex.LIBRARY_NAME, sha256_file(folder / ex.LIBRARY_NAME)))
    with pytest.warns(RuntimeWarning, match=r"sizeof\(casadi_real\) = 4"):
        fns = load_functions(cache_dir=tmp_path / "damaged")
    assert fns.source == "serialized"
    assert_allclose(fns.motion(x, u)[0], want, rtol=1e-12, atol=1e-12)


def test_relative_cache_dir_and_change_of_directory(cache, tmp_path, monkeypatch, rng):
    src = ex.folder_for(ex.compute_key(), cache)
    shutil.copytree(src, ex.folder_for(ex.compute_key(), tmp_path / "rel"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PLATOON_CACHE_DIR", "rel")
    info = cache_info()
    assert info.folder.is_absolute() and info.exists
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fns = load_functions()
    assert fns.folder == info.folder and fns.source == ("compiled" if HAS_CC else "serialized")
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)  # the library and the files were resolved to absolute paths
    x, y = rng.normal(size=(N, 4)), rng.normal(size=(N, 4)) + 5.0
    assert_allclose(fns.radar(x, y)[0], _reference("radar", [x, y])[0], rtol=1e-12, atol=1e-12)
    assert list(other.iterdir()) == []


def test_broadcast_empty_and_shapes(cache, rng):
    for source in ("auto", "serialized"):
        fns = load_functions(cache_dir=cache, source=source)
        x = rng.normal(size=(N, 4))
        u = np.array([30.0, 0.1])
        tiled = fns.motion_jacobian(x, np.tile(u, (N, 1)))[0]
        bcast = fns.motion_jacobian(x, u)[0]
        assert bcast.shape == (N, 4, 4) and bcast.flags.c_contiguous
        assert_allclose(bcast, tiled, rtol=0, atol=0)
        (one,) = fns.motion(x[0], u)
        assert one.shape == (1, 4)
        empty = fns.radar_jacobian(np.zeros((0, 4)), np.zeros((0, 4)))
        assert [e.shape for e in empty] == [(0, 3, 4), (0, 3, 4)]
        # Non-contiguous and integer inputs are accepted and give the same numbers.
        xt = np.asfortranarray(x)
        assert_allclose(fns.motion(xt, u)[0], fns.motion(x, u)[0], rtol=0, atol=0)
        assert_allclose(fns.gps(np.arange(8).reshape(2, 4))[0], [[0, 1, 3], [4, 5, 7]],
                        rtol=0, atol=0)
        # Finite differences of the motion model agree with its generated Jacobian.
        xs = rng.normal(size=(N, 4))
        (A,) = fns.motion_jacobian(xs, u)
        h = 1e-6
        for j in range(4):
            e = np.zeros(4)
            e[j] = h
            fd = (fns.motion(xs + e, u)[0] - fns.motion(xs - e, u)[0]) / (2 * h)
            assert_allclose(A[:, :, j], fd, rtol=1e-7, atol=1e-8)


def test_attributes(cache):
    fns = load_functions(cache_dir=cache)
    f = fns.radar_jacobian
    assert f.name == "radar_jacobian"
    assert f.input_names == ("x_i", "x_j") and f.input_sizes == (4, 4)
    assert f.output_names == ("dy_dx_i", "dy_dx_j") and f.output_shapes == ((3, 4), (3, 4))
    assert fns.key == ex.compute_key() and len(fns) == len(ex.function_names())
    with pytest.raises(AttributeError):
        _ = fns.no_such_function


def test_bad_input(cache):
    fns = load_functions(cache_dir=cache)
    with pytest.raises(TypeError, match="takes 2 inputs"):
        fns.motion(np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"input u must have shape \(3, 2\)"):
        fns.motion(np.zeros((3, 4)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"input x must have shape \(4,\)"):
        fns.motion(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="unknown generated function"):
        load_functions(["motion", "warp_drive"], cache_dir=cache)
    with pytest.raises(ValueError, match="source must be one of"):
        load_functions(cache_dir=cache, source="fast")


def test_batch_function_accepts_a_sparse_casadi_function(rng):
    # BatchFunction built directly (no folder) densifies the Jacobian's sparse output.
    bf = loader.BatchFunction(build_casadi("motion", jacobian=True))
    x, u = rng.normal(size=(N, 4)), rng.normal(size=(N, 2))
    assert_allclose(bf(x, u)[0], _reference("motion_jacobian", [x, u])[0], rtol=1e-13, atol=1e-13)


def test_cli_export(tmp_path, monkeypatch, capsys):
    from platoon.cli import main

    monkeypatch.setenv("PLATOON_CACHE_DIR", str(tmp_path / "cli-cache"))
    assert main(["export", "--no-compile", "--json", "--out", str(tmp_path / "copy")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["key"] == ex.compute_key() and info["functions"] == len(ex.function_names())
    assert info["compiled"] is False and info["created"] is True
    assert Path(info["folder"]) == ex.folder_for(info["key"], tmp_path / "cli-cache")
    assert (tmp_path / "copy" / ex.MANIFEST_NAME).is_file()
    assert main(["export", "--no-compile"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("reused ") and info["key"] in text
    assert f"functions {len(ex.function_names())}" in text
    empty = tmp_path / "empty-bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.delenv("CC", raising=False)
    assert main(["export", "--compile"]) == 2
    assert "no C compiler" in capsys.readouterr().err


def test_edit_after_import_is_not_stale(tmp_path):
    # The models module is imported, then its file is edited: the new key must come with code
    # generated from the edited file, not from the module still in memory.
    copy = tmp_path / "src"
    shutil.copytree(ROOT / "analysis", copy / "analysis",
                    ignore=shutil.ignore_patterns("__pycache__"))
    models = copy / "analysis" / "models.py"
    code = f"""
        import pathlib
        import analysis.models
        from analysis.export import compute_key
        from platoon.loader import load_functions
        before = compute_key()
        path = pathlib.Path({str(models)!r})
        old = "return [[x[0], x[1], x[3]]]"
        path.write_text(path.read_text().replace(old, "return [[x[0] + 7.0, x[1], x[3]]]"))
        f = load_functions(["gps"])
        print(before != f.key, f.gps([1.0, 2.0, 3.0, 0.5])[0][0, 0])
    """
    changed, gps0 = _run(code, _env(tmp_path / "cache", (copy, ROOT)), tmp_path).split()
    assert changed == "True"
    assert_allclose(float(gps0), 8.0, rtol=1e-15, atol=1e-15)


def test_call_plan_matches_the_checked_call(cache, rng):
    # A plan bound to strided views, broadcast parameters and preallocated outputs gives the
    # numbers of the validating __call__, again after the buffers are rewritten in place.
    for source in ("auto", "serialized"):
        fns = load_functions(cache_dir=cache, source=source)
        wide = rng.normal(size=(N, 9)) + 3.0       # columns: v_prev | x_prev | x_k
        v_prev, x_prev, x_k = wide[:, 0:1], wide[:, 1:5], wide[:, 5:9]
        p = np.array([50.0, 2.0, 4.0, 40.0])
        u_out, los_out = np.empty((N, 2)), np.empty((N, 3))
        plan = fns.guidance.plan([x_prev, x_k, v_prev, p], [u_out, los_out])
        assert plan.n == N and plan.outputs[0] is u_out
        for _ in range(2):
            got = plan()
            ref = _reference("guidance", [np.ascontiguousarray(x_prev), np.ascontiguousarray(x_k),
                                          np.ascontiguousarray(v_prev), p])
            for g, r, c in zip(got, ref, fns.guidance(x_prev, x_k, v_prev, p)):
                assert_allclose(g, c, rtol=0, atol=0)
                assert_allclose(g, r, rtol=1e-12, atol=1e-12)
            wide[...] = rng.normal(size=wide.shape) + 3.0
        # Matrix outputs are row-major per item, as from __call__.
        x = rng.normal(size=(N, 4))
        u = np.array([30.0, 0.1])
        jac = fns.radar_jacobian.plan([x, x + 2.0])
        for g, c in zip(jac(), fns.radar_jacobian(x, x + 2.0)):
            assert_allclose(g, c, rtol=0, atol=0)
        mj = fns.motion_jacobian.plan([x, u])
        assert_allclose(mj()[0], fns.motion_jacobian(x, u)[0], rtol=0, atol=0)
        empty = fns.motion.plan([np.zeros((0, 4)), u])
        assert empty()[0].shape == (0, 4)


def test_call_plan_rejects_bad_buffers(cache):
    fns = load_functions(cache_dir=cache)
    x, u = np.zeros((3, 4)), np.zeros((3, 2))
    with pytest.raises(TypeError, match="takes 2 inputs"):
        fns.motion.plan([x])
    with pytest.raises(TypeError, match="float64"):
        fns.motion.plan([x.astype(np.float32), u])
    with pytest.raises(ValueError, match="contiguous last axis"):
        fns.motion.plan([np.zeros((4, 3)).T, u])
    with pytest.raises(ValueError, match=r"input u of a plan must have shape \(3, 2\)"):
        fns.motion.plan([x, np.zeros((2, 2))])
    with pytest.raises(ValueError, match="output xdot"):
        fns.motion.plan([x, u], [np.zeros((3, 3))])
    with pytest.raises(TypeError, match="1 outputs"):
        fns.motion.plan([x, u], [np.zeros((3, 4)), np.zeros((3, 4))])
