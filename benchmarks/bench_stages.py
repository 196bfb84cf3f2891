"""The stages of one city-scale step, this tree against another commit, interleaved.

Reference: the same ``metro`` run (``bench_scale.py --one AGENTS``: per-platoon EKFs, monitors
on, records streamed) from the tree of ``--against`` (a git commit or branch, exported with
``git archive`` into a temporary folder), measured in alternation with this tree: round after
round one child process of each, so that both see the same load. Prints, per stage of
:meth:`platoon.simulate.Simulation.step`, the median over the rounds of the wall time per
simulated second (ms) of the reference and of this tree, their ratio, and the same for the
stages around the estimator (guidance, truth, measurements, record, monitor) together.

    python benchmarks/bench_stages.py --against main [--agents 100000] [--duration 10]
        [--rounds 5]

The stages' times are the main thread's: work a stage hands to a helper thread (the chunk
writer, the next step's process noise) counts where the main thread waits for it.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STAGES = ("separation", "guidance", "truth", "predict", "measurements", "correct", "monitor", "record")
AROUND = ("guidance", "truth", "measurements", "record", "monitor")


def export_tree(ref: str, folder: Path) -> Path:
    """The files of commit ``ref`` of this repository under ``folder`` (``git archive``)."""
    tar = folder / "tree.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", "-o", str(tar), ref], check=True)
    with tarfile.open(tar) as t:
        t.extractall(folder / "tree", filter="data")
    return folder / "tree"


def one_run(tree: Path, agents: int, duration: float) -> dict:
    """``bench_scale.py --one`` of ``tree`` in a child process with ``tree`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    proc = subprocess.run([sys.executable, str(tree / "benchmarks" / "bench_scale.py"), "--one", str(agents),
                           "--duration", str(duration)], capture_output=True, text=True, env=env, cwd=tree)
    if proc.returncode != 0:
        raise RuntimeError(f"{tree}: child failed: {proc.stderr.strip()[-400:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def table(runs: dict, duration: float) -> list[str]:
    """Rows ``stage, reference ms, this ms, ratio`` (medians per simulated second)."""
    def med(tag, keys):
        return 1e3 * statistics.median(sum(r["stages_s"].get(k, 0.0) for k in keys) for r in runs[tag]) / duration

    rows = [f"{'stage':22s} {'reference':>10s} {'this tree':>10s} {'ratio':>7s}   (ms per simulated s)"]
    for name, keys in [(k, (k,)) for k in STAGES] + [("around the estimator", AROUND)]:
        a, b = med("reference", keys), med("this", keys)
        rows.append(f"{name:22s} {a:10.1f} {b:10.1f} {a / b if b else float('nan'):7.2f}")
    walls = {tag: 1e3 * statistics.median(r["wall_s"] for r in runs[tag]) / duration for tag in runs}
    rows.append(f"{'wall':22s} {walls['reference']:10.1f} {walls['this']:10.1f} "
                f"{walls['reference'] / walls['this']:7.2f}")
    rss = {tag: max(r["peak_rss_bytes"] for r in runs[tag]) / 2**30 for tag in runs}
    rows.append(f"{'peak RSS (GiB, max)':22s} {rss['reference']:10.2f} {rss['this']:10.2f}")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="git commit or branch of the reference tree")
    ap.add_argument("--agents", type=int, default=100000, help="agents (default 100000)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s per run (default 10)")
    ap.add_argument("--rounds", type=int, default=5, help="runs of each tree, alternated (default 5)")
    args = ap.parse_args(argv)
    if args.agents < 1 or args.duration <= 0 or args.rounds < 1:
        ap.error(f"--agents, --duration and --rounds must be positive, got {args.agents}, "
                 f"{args.duration}, {args.rounds}")
    with tempfile.TemporaryDirectory(prefix="bench-stages-") as tmp:
        trees = {"reference": export_tree(args.against, Path(tmp)), "this": ROOT}
        runs = {tag: [] for tag in trees}
        for r in range(args.rounds):
            for tag, tree in trees.items():
                runs[tag].append(one_run(tree, args.agents, args.duration))
                print(f"round {r + 1}/{args.rounds} {tag}: {runs[tag][-1]['wall_s'] / args.duration:.3f} s "
                      f"per simulated s", file=sys.stderr, flush=True)
    print(f"metro, {args.agents} agents, {args.duration:g} s simulated, median of {args.rounds} alternated "
          f"runs each; reference {args.against}")
    print("\n".join(table(runs, args.duration)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
