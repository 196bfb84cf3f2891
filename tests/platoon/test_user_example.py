"""The README's "Generated functions in your own code" runs as written, and a C program of the
project's own, compiled against the generated C sources, agrees with Python."""
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis import export as ex
from platoon.loader import load_functions

ROOT = Path(__file__).resolve().parents[2]
C_EXAMPLE = Path(__file__).resolve().parent / "c_example" / "main.c"


def _section_blocks():
    text = (ROOT / "README.md").read_text()
    start = text.index("## Generated functions in your own code")
    end = text.index("\n## ", start + 1)
    return re.findall(r"```(\w+)\n(.*?)```", text[start:end], flags=re.S)


def _env(cache):
    env = dict(os.environ, PLATOON_CACHE_DIR=str(cache))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def test_readme_example_runs(tmp_path):
    blocks = _section_blocks()
    assert [lang for lang, _ in blocks] == ["python", "bash", "python"]
    env = _env(tmp_path / "cache")
    work = tmp_path / "user"
    work.mkdir()
    # Block 1: the batched loader, then the state it computed, saved for the checks below.
    code = blocks[0][1] + "\nnp.savez('example.npz', x=x, A=A, y=y)\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] in ("compiled", "serialized")
    # Block 2: the shell command, run through this interpreter.
    for line in blocks[1][1].strip().splitlines():
        argv = shlex.split(line)
        assert argv[0] == "platoon"
        done = subprocess.run([sys.executable, "-m", "platoon", *argv[1:]], cwd=work, env=env,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
    assert (work / "generated" / "motion.casadi").is_file()
    # Block 3: plain CasADi on the copy.
    done = subprocess.run([sys.executable, "-c", blocks[2][1]], cwd=work, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    printed = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", done.stdout)]
    assert_allclose(printed, [30.0, 0.0, 0.0, 0.05], rtol=1e-6, atol=1e-9)

    # Oracle: Eq. 4 integrated by hand with the same Euler steps, and its closed-form Jacobian.
    res = np.load(work / "example.npz")
    x = np.array([[0.0, 0.0, 300.0, 0.0], [-50.0, 0.0, 300.0, 0.0]])
    v, w = 30.0, np.radians(3.0)
    for _ in range(100):
        x = x + 0.1 * np.stack([v * np.cos(x[:, 3]), v * np.sin(x[:, 3]), 0 * x[:, 3],
                                np.full(2, w)], axis=1)
    assert_allclose(res["x"], x, rtol=1e-12, atol=1e-9)
    A = np.zeros((2, 4, 4))
    A[:, 0, 3] = -v * np.sin(x[:, 3])
    A[:, 1, 3] = v * np.cos(x[:, 3])
    assert_allclose(res["A"], A, rtol=1e-12, atol=1e-12)
    d = x[0] - x[1]
    y = [np.hypot(d[0], d[1]), np.arctan2(d[1], d[0]) - x[1, 3], 0.0]
    assert_allclose(res["y"][0], y, rtol=1e-12, atol=1e-12)


def test_c_program_against_generated_sources(tmp_path, rng):
    cc = ex.find_compiler()
    if cc is None:
        pytest.skip("no C compiler on PATH: the C example cannot be built")
    result = ex.export_functions(tmp_path / "generated", cache_dir=tmp_path / "cache", compile=False)
    folder = result.out
    exe = tmp_path / "c_example"
    build = subprocess.run(
        [cc, "-O2", "-std=c99", "-Wall", "-I", str(folder), str(C_EXAMPLE),
         str(folder / ex.C_SOURCE), "-lm", "-o", str(exe)],
        capture_output=True, text=True, timeout=300,
    )
    assert build.returncode == 0, build.stderr

    n, steps, dt = 5, 40, 0.05
    x0 = np.column_stack([rng.uniform(-100, 100, n), rng.uniform(-100, 100, n),
                          rng.uniform(150, 300, n), rng.uniform(-np.pi, np.pi, n)])
    u = np.column_stack([rng.uniform(10, 40, n), rng.uniform(-0.1, 0.1, n)])
    stdin = f"{n} {steps} {dt!r}\n" + "\n".join(
        " ".join(repr(float(v)) for v in row) for row in np.hstack([x0, u])) + "\n"
    run = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    rows = {"x": [], "A": [], "y": []}
    for line in run.stdout.splitlines():
        tag, _, *values = line.split()
        rows[tag].append([float(v) for v in values])
    got_x, got_A, got_y = (np.array(rows[t]) for t in ("x", "A", "y"))

    fns = load_functions(["motion", "motion_jacobian", "radar"], cache_dir=tmp_path / "cache")
    x = x0.copy()
    for _ in range(steps):
        x = x + dt * fns.motion(x, u)[0]
    assert_allclose(got_x, x, rtol=1e-12, atol=1e-12)
    assert_allclose(got_A.reshape(n, 4, 4), fns.motion_jacobian(x, u)[0], rtol=1e-12, atol=1e-12)
    assert_allclose(got_y, fns.radar(x[:-1], x[1:])[0], rtol=1e-12, atol=1e-12)
