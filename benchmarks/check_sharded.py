"""Sharded against unsharded: the same metro run with and without ``--workers``, compared.

Runs ``platoon simulate metro --set airspace.platoons=P --set duration_s=D --seed S --json``
twice (once as one process, once with ``--workers W``, a local Dask cluster) and compares:

- ``summary.json`` key by key: the same keys apart from ``sharding``; every value equal apart
  from ``wall_time_s``, ``real_time_factor``, ``sharding``, ``figures`` (drawn by a small
  unsharded run only), ``recording.chunks`` (one count per shard) and ``recording.folder``;
  the largest relative difference of a float;
- the streamed records (above 1,000 agents; ``platoon.results.open_chunks`` of each
  ``result.chunks``, the shards' chunks joined by platoon): the largest relative difference
  of each variable.

Prints both and exits 0 when they agree to ``--rtol`` (1e-9 by default: the batched filters
sum in a batch-dependent order), 1 otherwise, 2 for a bad argument.

    python benchmarks/check_sharded.py [--platoons 1112] [--duration 20] [--seed 7] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: Summary entries that differ by design between the two runs (a small fleet's unsharded run
#: also draws its figures, a sharded one has no records in one place to draw them from).
SKIP = {"wall_time_s", "real_time_factor", "sharding", "figures"}
SKIP_PATHS = {"/recording/chunks", "/recording/folder"}


def compare_summaries(a, b, path=""):
    """Differences between two summaries.

    Parameters
    ----------
    a, b : dict
        The unsharded and the sharded ``summary.json``.
    path : str
        Where in the summary (for the messages).

    Returns
    -------
    tuple
        ``(list of str, float)``: the entries that differ other than by float rounding, and the
        largest relative difference of a float entry.
    """
    diffs, worst = [], 0.0
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            p = f"{path}/{k}"
            if k in SKIP or p in SKIP_PATHS:
                continue
            if k not in a or k not in b:
                diffs.append(f"{p}: only in the {'sharded' if k in b else 'unsharded'} run")
                continue
            d, w = compare_summaries(a[k], b[k], p)
            diffs += d
            worst = max(worst, w)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} against {len(b)} entries"], 0.0
        for i, (x, y) in enumerate(zip(a, b)):
            d, w = compare_summaries(x, y, f"{path}[{i}]")
            diffs += d
            worst = max(worst, w)
    elif isinstance(a, float) and isinstance(b, float):
        if not (a == b or (math.isnan(a) and math.isnan(b))):
            worst = abs(a - b) / max(abs(a), abs(b))
    elif a != b:
        diffs.append(f"{path}: {a!r} against {b!r}")
    return diffs, worst


def compare_records(a, b):
    """Largest relative difference of each variable of two record datasets (``{name: float}``).

    Raises
    ------
    ValueError
        If the datasets' sizes, variables or NaN patterns differ.
    """
    if dict(a.sizes) != dict(b.sizes) or set(a.data_vars) != set(b.data_vars):
        raise ValueError(f"the records differ in shape: {dict(a.sizes)} against {dict(b.sizes)}")
    out = {}
    for name in sorted(a.data_vars):
        x, y = np.asarray(a[name].values, float), np.asarray(b[name].values, float)
        if not np.array_equal(np.isnan(x), np.isnan(y)):
            raise ValueError(f"{name}: NaN at other places")
        m = ~np.isnan(x)
        scale = np.abs(x[m]).max() if m.any() else 0.0
        out[name] = float(np.abs(x[m] - y[m]).max() / scale) if scale > 0 else 0.0
    return out


def _run(argv, out):
    cmd = [sys.executable, "-m", "platoon", "simulate", "metro", *argv, "--json", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines()
        raise RuntimeError(f"{' '.join(cmd[2:])}: {lines[-1] if lines else proc.returncode}")
    return json.loads((Path(out) / "summary.json").read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--platoons", type=int, default=1112, help="airspace.platoons (default 1112)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time, s (default 20)")
    ap.add_argument("--seed", type=int, default=7, help="seed of both runs (default 7)")
    ap.add_argument("--workers", type=int, default=2, help="local Dask workers (default 2)")
    ap.add_argument("--rtol", type=float, default=1e-9, help="relative tolerance (default 1e-9)")
    args = ap.parse_args(argv)
    if args.platoons < 1 or args.workers < 1 or not args.duration > 0 or not args.rtol >= 0:
        ap.error(f"--platoons and --workers must be >= 1, --duration > 0 and --rtol >= 0, got "
                 f"{args.platoons}, {args.workers}, {args.duration} and {args.rtol}")
    from platoon.config import load_scenario
    from platoon.results import open_chunks

    try:  # the layout's limits before either run starts
        load_scenario("metro", {"airspace.platoons": args.platoons, "duration_s": args.duration})
    except ValueError as exc:
        ap.error(str(exc))

    common = ["--set", f"airspace.platoons={args.platoons}", "--set", f"duration_s={args.duration:g}",
              "--seed", str(args.seed)]
    with tempfile.TemporaryDirectory(prefix="check-sharded-") as tmp:
        a = _run(common, Path(tmp) / "one")
        b = _run(common + ["--workers", str(args.workers)], Path(tmp) / "sharded")
        diffs, worst = compare_summaries(a, b)
        streamed = (Path(tmp) / "one" / "result.chunks").is_dir()
        rec = compare_records(open_chunks(Path(tmp) / "one" / "result.chunks"),
                              open_chunks(Path(tmp) / "sharded" / "result.chunks")) if streamed else {}
    print(f"metro, {a['n_agents']} agents, {args.duration:g} s, seed {args.seed}: one process "
          f"against {args.workers} workers")
    print(f"summary.json: {len(diffs)} entries differ other than by rounding; largest relative "
          f"difference of a number {worst:.2g}")
    for d in diffs[:20]:
        print(f"    {d}")
    if rec:
        name = max(rec, key=rec.get)
        where = f" ({name})" if rec[name] > 0 else ", none in any"
        print(f"records: largest relative difference {rec[name]:.2g}{where} of {len(rec)} variables")
    ok = not diffs and worst <= args.rtol and all(v <= args.rtol for v in rec.values())
    print(f"agree to {args.rtol:g}: {'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
