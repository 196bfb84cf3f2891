"""Parameter sweeps over scenarios, run on Dask, stored case by case, gathered into one Dataset.

A *sweep spec* (TOML) names a base scenario and the values to vary::

    base = "figure8"                  # a shipped scenario name, or a TOML path (relative to
                                      # this file)
    seeds = [1, 2, 3]                 # a dimension of the result (default: the base's seed)
    metrics = ["collisions", "rmse_x_m_max"]   # optional subset of METRICS

    [overrides]                       # applied to every case
    duration_s = 120.0

    [grid]                            # full factorial: one dimension per key
    "sensors.gps_interval_s" = [1.0, 30.0, 120.0]
    "sensors.sensing_range_m" = [55.0, 105.0]

    [monte_carlo]                     # n random samples: a dimension "sample"
    n = 16
    seed = 7
    [monte_carlo.parameters]
    "guidance.k_target" = { distribution = "uniform", low = 1.0, high = 3.0 }
    "sensors.radar_azimuth_deg" = { distribution = "loguniform", low = 0.1, high = 2.0 }
    "guidance.velocity" = { distribution = "choice", values = ["downstream", "upstream"] }

Every key is a dotted scenario key understood by ``platoon.config.load_scenario(...,
overrides=...)`` (``tests/test_doctests.py`` loads this example's first case). Cases are the
product grid x samples x seeds.

Execution (:func:`run_sweep`): each case is submitted with ``client.submit`` to a Dask
``distributed`` client (a ``LocalCluster`` of worker processes by default, or an existing
scheduler by address) and gathered with ``as_completed``: Dask is the scheduler. As each case
finishes, its result (or its error and traceback: a case that raises does not stop the sweep)
is written atomically to ``RESULTS.nc.parts/<case hash>.json``. The hash covers the case's
parameters and seed, the text of the base scenario file and the code version
(:func:`code_version`: a digest of the toolkit's sources), so a sweep interrupted and started
again with the same command computes only the cases not yet stored, and ends with the same
Dataset as an uninterrupted run. Cases stored as failed are computed again by a rerun (a
failure may come from a lost worker), unless ``retry_failed=False`` (``--keep-failed``).
At the end the parts of the spec's cases are gathered into one :class:`xarray.Dataset` (a
dimension per swept key, plus ``sample`` and ``seed``; the summary metrics as variables; an
``error`` string variable, empty for a case that succeeded, with NaN metrics otherwise),
written atomically to netCDF. Before any work :func:`run_sweep` checks the spec, the first case
(its keys and its memory, :func:`platoon.memory.check_memory`), ``out`` (:func:`check_sweep_out`)
and that the scheduler answers (:func:`check_scheduler`, a 3 s connection timeout); seeds (and
``monte_carlo.seed``) are integers from 0 to 2**64 - 1.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
import tomllib
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis.checks import check_seed
from analysis.files import atomic_path, check_output_dir, write_json_atomic

#: Folder of the shipped sweep specifications (``platoon sweep NAME`` finds them by name).
SWEEP_DIR = Path(__file__).resolve().parent / "sweeps"

__all__ = [
    "METRICS",
    "AGENT_METRICS",
    "SweepSpec",
    "Case",
    "SweepOutcome",
    "load_sweep",
    "code_version",
    "case_metrics",
    "run_case",
    "run_sweep",
    "assemble",
    "parts_dir",
    "check_sweep_out",
    "check_scheduler",
]

#: Scalar metrics collected per case, name -> (how it comes from ``summary()``, unit).
METRICS = {
    "collisions": ("summary['collisions'] (a count, or the length of a list of events)", "1"),
    "min_separation_m": ("summary['min_separation_m']", "m"),
    "rmse_x_m_max": ("max over agents of rmse_x_m", "m"),
    "rmse_y_m_max": ("max over agents of rmse_y_m", "m"),
    "max_sigma_x_m": ("max over agents of max_sigma_x_m", "m"),
    "max_sigma_y_m": ("max over agents of max_sigma_y_m", "m"),
    "nees_xy_mean": ("mean over agents of nees_xy_mean", "1"),
    "wall_time_s": ("summary['wall_time_s']", "s"),
}
#: Per-agent metrics (a dimension ``agent``, padded with NaN), name -> (summary key, unit).
AGENT_METRICS = {
    "agent_rmse_x_m": ("rmse_x_m", "m"),
    "agent_rmse_y_m": ("rmse_y_m", "m"),
    "agent_max_sigma_x_m": ("max_sigma_x_m", "m"),
    "agent_max_sigma_y_m": ("max_sigma_y_m", "m"),
    "agent_nees_xy_mean": ("nees_xy_mean", "1"),
}
_DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "integers": ("low", "high"),
    "choice": ("values",),
}
_SPEC_KEYS = {"base", "seeds", "metrics", "overrides", "grid", "monte_carlo"}


def _scalar_ok(v):
    return isinstance(v, (bool, int, float, str))


@dataclass(frozen=True)
class Case:
    """One run of a sweep.

    Attributes
    ----------
    index : tuple of int
        Position in the result's dimensions (grid keys, then ``sample`` if any, then ``seed``).
    params : dict
        Swept values of this case (dotted key -> value).
    seed : int or None
        Simulation seed (None: the base scenario's).
    overrides : dict
        All overrides given to the scenario loader (fixed ones and swept ones).
    key : str
        Content hash of the case (hex).
    """

    index: tuple
    params: dict
    seed: int | None
    overrides: dict
    key: str


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec (see the module docstring for the TOML form).

    Attributes
    ----------
    base : str
        Scenario name or absolute path of the base scenario file.
    base_text : str
        Content of the base scenario file (hashed into the case keys).
    seeds : tuple
        Seeds (a dimension); ``(None,)`` for the base scenario's seed.
    metrics : tuple of str
        Scalar metrics to collect (names of :data:`METRICS`).
    overrides : dict
        Overrides applied to every case.
    grid : dict
        Dotted key -> tuple of values (full factorial).
    samples : dict
        Dotted key -> tuple of ``n`` sampled values (Monte Carlo), empty without it.
    source : str
        Where the spec came from (file path), for messages.
    """

    base: str
    base_text: str
    seeds: tuple
    metrics: tuple
    overrides: dict
    grid: dict
    samples: dict = field(default_factory=dict)
    source: str = "<spec>"

    @property
    def dims(self) -> tuple:
        """Dimension names of the result, in order."""
        d = tuple(self.grid)
        if self.samples:
            d += ("sample",)
        return d + ("seed",)

    @property
    def shape(self) -> tuple:
        """Dimension sizes of the result, in order."""
        s = tuple(len(v) for v in self.grid.values())
        if self.samples:
            s += (len(next(iter(self.samples.values()))),)
        return s + (len(self.seeds),)

    def cases(self, version: str | None = None) -> list:
        """All cases, in C order of :attr:`dims`.

        Parameters
        ----------
        version : str, optional
            Code version hashed into the keys; default :func:`code_version` now.

        Returns
        -------
        list of Case
        """
        version = code_version() if version is None else version
        n_samples = len(next(iter(self.samples.values()))) if self.samples else 0
        ranges = [range(len(v)) for v in self.grid.values()]
        if self.samples:
            ranges.append(range(n_samples))
        ranges.append(range(len(self.seeds)))
        out = []
        for index in itertools.product(*ranges):
            params = {k: vals[i] for (k, vals), i in zip(self.grid.items(), index)}
            if self.samples:
                params.update({k: vals[index[len(self.grid)]] for k, vals in self.samples.items()})
            seed = self.seeds[index[-1]]
            overrides = {**self.overrides, **params}
            payload = json.dumps(
                {"base": self.base_text, "overrides": overrides, "seed": seed,
                 "version": version}, sort_keys=True, default=str,
            )
            key = hashlib.sha256(payload.encode()).hexdigest()[:24]
            out.append(Case(tuple(index), params, seed, overrides, key))
        return out


#: Source files whose content enters :func:`code_version`: everything a case's numbers
#: depend on (the models, the simulation core and the airspace), not the CLI, plots or docs.
VERSIONED_SOURCES = (
    "analysis/models.py", "analysis/angles.py", "platoon/loader.py", "platoon/config.py", "platoon/paths.py",
    "platoon/guidance.py", "platoon/sensors.py", "platoon/ekf.py", "platoon/simulate.py",
    "platoon/results.py", "platoon/metrics.py", "platoon/airspace.py", "platoon/monitors.py",
)


def code_version() -> str:
    """Digest of the toolkit version and of the sources a case's numbers depend on.

    The sources are :data:`VERSIONED_SOURCES`: editing one of them makes stored cases stale.

    Returns
    -------
    str
        Hex digest, 16 characters.
    """
    import platoon

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(platoon.__version__.encode())
    for rel in VERSIONED_SOURCES:
        p = root / rel
        if p.is_file():
            h.update(rel.encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _resolve_base(base, spec_dir: Path):
    if not isinstance(base, str) or not base:
        raise TypeError(f"base must be a scenario name or a TOML path, got {base!r}")
    if base.endswith(".toml") or "/" in base or os.sep in base:
        path = Path(base)
        if not path.is_absolute():
            path = (spec_dir / path).resolve()
        if not path.is_file():
            raise ValueError(f"base scenario file {base!r} not found (looked for {path})")
        return str(path), path.read_text()
    shipped = Path(__file__).resolve().parent / "scenarios" / f"{base}.toml"
    if not shipped.is_file():
        names = sorted(p.stem for p in shipped.parent.glob("*.toml") if not p.stem.startswith("sweep_"))
        raise ValueError(f"unknown base scenario {base!r}; shipped scenarios: {names}")
    return base, shipped.read_text()


def _sample(name, dist: dict, n: int, rng, where):
    if not isinstance(dist, dict) or "distribution" not in dist:
        raise ValueError(
            f"{where}: monte_carlo.parameters.{name} must be a table with 'distribution' "
            f"(one of {sorted(_DISTRIBUTIONS)}), got {dist!r}"
        )
    kind = dist["distribution"]
    if kind not in _DISTRIBUTIONS:
        raise ValueError(
            f"{where}: monte_carlo.parameters.{name}: distribution must be one of "
            f"{sorted(_DISTRIBUTIONS)}, got {kind!r}"
        )
    need = set(_DISTRIBUTIONS[kind])
    got = set(dist) - {"distribution"}
    if got != need:
        raise ValueError(
            f"{where}: monte_carlo.parameters.{name}: a {kind} distribution takes keys "
            f"{sorted(need)}, got {sorted(got)}"
        )
    if kind == "choice":
        vals = dist["values"]
        if not isinstance(vals, list) or not vals or not all(_scalar_ok(v) for v in vals):
            raise ValueError(f"{where}: monte_carlo.parameters.{name}.values must be a non-empty list of scalars")
        return tuple(vals[i] for i in rng.integers(0, len(vals), n))
    a, b = (dist[k] for k in _DISTRIBUTIONS[kind])
    for k, v in ((_DISTRIBUTIONS[kind][0], a), (_DISTRIBUTIONS[kind][1], b)):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TypeError(f"{where}: monte_carlo.parameters.{name}.{k} must be a number, got {v!r}")
    if kind == "uniform":
        if not b > a:
            raise ValueError(f"{where}: monte_carlo.parameters.{name}: need high > low, got {a}, {b}")
        return tuple(float(v) for v in rng.uniform(a, b, n))
    if kind == "loguniform":
        if not (a > 0 and b > a):
            raise ValueError(f"{where}: monte_carlo.parameters.{name}: need 0 < low < high, got {a}, {b}")
        return tuple(float(v) for v in np.exp(rng.uniform(math.log(a), math.log(b), n)))
    if kind == "normal":
        if not b >= 0:
            raise ValueError(f"{where}: monte_carlo.parameters.{name}: need std >= 0, got {b}")
        return tuple(float(v) for v in rng.normal(a, b, n))
    if not (isinstance(a, int) and isinstance(b, int) and b >= a):
        raise ValueError(f"{where}: monte_carlo.parameters.{name}: integers need integer low <= high, got {a}, {b}")
    return tuple(int(v) for v in rng.integers(a, b + 1, n))


def load_sweep(spec: str | os.PathLike | dict, *,
               base_dir: str | os.PathLike | None = None) -> SweepSpec:
    """Read and validate a sweep spec.

    Parameters
    ----------
    spec : str, pathlib.Path or dict
        Path of a TOML file, or the already-parsed table.
    base_dir : str or pathlib.Path, optional
        Folder against which a relative ``base`` path is resolved; default the spec file's
        folder (or the working directory for a dict).

    Returns
    -------
    SweepSpec
    """
    table, where, spec_dir = _read_spec(spec, base_dir)
    unknown = sorted(set(table) - _SPEC_KEYS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; accepted: {sorted(_SPEC_KEYS)}")
    if "base" not in table:
        raise ValueError(f"{where}: missing 'base' (the scenario to sweep over)")
    base, base_text = _resolve_base(table["base"], spec_dir)
    seeds = _parse_seeds(table.get("seeds"), where)
    metrics = table.get("metrics", list(METRICS))
    if not isinstance(metrics, list) or not metrics or any(m not in METRICS for m in metrics):
        raise ValueError(f"{where}: metrics must be a non-empty list of {list(METRICS)}, got {metrics!r}")
    overrides = table.get("overrides", {})
    if not isinstance(overrides, dict):
        raise TypeError(f"{where}: [overrides] must be a table, got {overrides!r}")
    overrides = _flatten(overrides)
    grid = _parse_grid(table.get("grid", {}), where)
    samples = _parse_monte_carlo(table.get("monte_carlo"), where)
    clash = (set(grid) & set(samples)) | ((set(grid) | set(samples)) & set(overrides))
    if clash:
        raise ValueError(f"{where}: key(s) {sorted(clash)} appear in more than one of grid, monte_carlo, overrides")
    reserved = {"sample", "seed", "agent"} & set(grid)
    if reserved:
        raise ValueError(f"{where}: grid keys {sorted(reserved)} are reserved dimension names; use 'seeds'")
    return SweepSpec(base, base_text, seeds, tuple(metrics), overrides, grid, samples, where)


def _read_spec(spec, base_dir) -> tuple:
    """``(table, where, spec_dir)`` of a spec given as a dict, a TOML path or a shipped name."""
    if isinstance(spec, dict):
        return spec, "<sweep spec>", Path(base_dir or ".")
    if not isinstance(spec, (str, Path)):
        raise TypeError(f"spec must be a path or a dict, got {type(spec).__name__}")
    path = Path(spec)
    if not path.is_file() and (SWEEP_DIR / f"{spec}.toml").is_file():
        path = SWEEP_DIR / f"{spec}.toml"  # a shipped sweep, by name
    if not path.is_file():
        shipped = sorted(q.stem for q in SWEEP_DIR.glob("*.toml"))
        raise ValueError(f"sweep spec {str(spec)!r} not found: give a TOML file or one of {shipped}")
    try:
        table = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return table, str(path), Path(base_dir) if base_dir else path.resolve().parent


def _parse_seeds(seeds, where: str) -> tuple:
    if seeds is None:
        return (None,)
    if not isinstance(seeds, list) or not seeds:
        raise ValueError(f"{where}: seeds must be a non-empty list of integers, got {seeds!r}")
    for k, s in enumerate(seeds):
        check_seed(s, f"{where}: seeds[{k}]")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{where}: seeds must be distinct, got {seeds!r}")
    return tuple(seeds)


def _parse_grid(grid_t, where: str) -> dict:
    if not isinstance(grid_t, dict):
        raise TypeError(f"{where}: [grid] must be a table, got {grid_t!r}")
    grid = {}
    for k, vals in _flatten(grid_t).items():
        if not isinstance(vals, list) or not vals or not all(_scalar_ok(v) for v in vals):
            raise ValueError(f"{where}: grid.{k} must be a non-empty list of scalar values, got {vals!r}")
        if len(set(map(repr, vals))) != len(vals):
            raise ValueError(f"{where}: grid.{k} has repeated values {vals!r}")
        grid[k] = tuple(vals)
    return grid


def _parse_monte_carlo(mc, where: str) -> dict:
    if mc is None:
        return {}
    if not isinstance(mc, dict) or set(mc) - {"n", "seed", "parameters"}:
        raise ValueError(f"{where}: [monte_carlo] takes n, seed and [monte_carlo.parameters], got {mc!r}")
    n = mc.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"{where}: monte_carlo.n must be a positive integer, got {n!r}")
    mc_seed = check_seed(mc.get("seed", 0), f"{where}: monte_carlo.seed")
    params = mc.get("parameters", {})
    if not isinstance(params, dict) or not params:
        raise ValueError(f"{where}: [monte_carlo.parameters] must list at least one parameter")
    rng = np.random.default_rng(mc_seed)
    return {k: _sample(k, dist, n, rng, where)
            for k, dist in _flatten(params, leaf=lambda d: "distribution" in d).items()}


def _flatten(table, prefix="", leaf=None):
    # TOML lets users write either "a.b" = v or [a] b = v; both become "a.b".
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not (leaf and leaf(v)):
            out.update(_flatten(v, key + ".", leaf))
        else:
            out[key] = v
    return out


# ---------------------------------------------------------------------------------------------
# Running one case
# ---------------------------------------------------------------------------------------------


def case_metrics(summary: dict) -> dict:
    """The :data:`METRICS` and :data:`AGENT_METRICS` of one simulation summary.

    Parameters
    ----------
    summary : dict
        ``SimulationResult.summary()``: keys ``collisions``, ``min_separation_m``,
        ``wall_time_s`` and ``agents`` (list of dicts with ``platoon``, ``index``,
        ``rmse_x_m``, ``rmse_y_m``, ``max_sigma_x_m``, ``max_sigma_y_m``, ``nees_xy_mean``).

    Returns
    -------
    dict
        Scalar metrics (float, NaN when missing) and, under ``"agents"``, the per-agent lists
        of :data:`AGENT_METRICS` plus ``platoon`` and ``index``.
    """
    def num(v):
        if v is None:
            return math.nan
        if isinstance(v, (list, tuple)):
            return float(len(v))
        return float(v)

    agents = summary.get("agents", []) or []

    def agg(key, fn):
        vals = [num(a.get(key)) for a in agents]
        vals = [v for v in vals if not math.isnan(v)]
        return float(fn(vals)) if vals else math.nan

    out = {
        "collisions": num(summary.get("collisions")),
        "min_separation_m": num(summary.get("min_separation_m")),
        "rmse_x_m_max": agg("rmse_x_m", max),
        "rmse_y_m_max": agg("rmse_y_m", max),
        "max_sigma_x_m": agg("max_sigma_x_m", max),
        "max_sigma_y_m": agg("max_sigma_y_m", max),
        "nees_xy_mean": agg("nees_xy_mean", np.mean),
        "wall_time_s": num(summary.get("wall_time_s")),
    }
    out["agents"] = {
        name: [num(a.get(key)) for a in agents] for name, (key, _) in AGENT_METRICS.items()
    }
    out["agents"]["platoon"] = [int(a.get("platoon", -1)) for a in agents]
    out["agents"]["index"] = [int(a.get("index", -1)) for a in agents]
    return out


def run_case(base: str, overrides: dict, seed: int | None) -> dict:
    """Load the base scenario with the case's overrides, simulate it, return its summary.

    Parameters
    ----------
    base : str
        Scenario name or TOML path.
    overrides : dict
        Dotted key -> value, passed to ``load_scenario``.
    seed : int or None
        Simulation seed; None for the scenario's own.

    Returns
    -------
    dict
        ``SimulationResult.summary()``.
    """
    from platoon.config import load_scenario
    from platoon.memory import check_memory
    from platoon.simulate import simulate

    config = load_scenario(base, overrides=dict(overrides))
    check_memory(config)  # a case too large for the worker is a failed case, not a killed worker
    return simulate(config, seed=seed).summary()


def _execute(runner, case: Case, base: str) -> dict:
    # Runs on a worker; never raises, so that one failing case does not stop the sweep.
    t0 = time.perf_counter()
    record = {"key": case.key, "index": list(case.index), "params": case.params,
              "seed": case.seed, "base": base}
    try:
        summary = runner(base, case.overrides, case.seed)
        record.update(status="ok", metrics=case_metrics(summary), error="", traceback="")
    except Exception as exc:  # recorded with its traceback; the sweep goes on
        record.update(status="error", metrics=None, error=f"{type(exc).__name__}: {exc}",
                      traceback=traceback.format_exc())
    record["elapsed_s"] = time.perf_counter() - t0
    return record


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# ---------------------------------------------------------------------------------------------
# The sweep
# ---------------------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    dataset : xarray.Dataset
        The gathered results (also written to ``out``).
    out : pathlib.Path
        The netCDF file.
    parts : pathlib.Path
        The folder of per-case records.
    total, computed, skipped, failed : int
        Numbers of cases: all of the spec's, computed in this run, found already stored,
        failed (stored as failed at the end).
    complete : bool
        Whether every case is stored (False after ``max_cases`` stopped the run early).
    """

    dataset: object
    out: Path
    parts: Path
    total: int
    computed: int
    skipped: int
    failed: int
    complete: bool


def parts_dir(out: str | os.PathLike) -> Path:
    """Folder of the per-case records of the sweep writing ``out``.

    Parameters
    ----------
    out : str or pathlib.Path
        The netCDF output path.

    Returns
    -------
    pathlib.Path
        ``<out>.parts``.
    """
    out = Path(out)
    return out.with_name(out.name + ".parts")


def _stored(parts: Path, cases, retry_failed: bool):
    done = {}
    for c in cases:
        p = parts / f"{c.key}.json"
        if p.is_file():
            try:
                rec = json.loads(p.read_text())
            except (OSError, json.JSONDecodeError):
                continue  # a damaged record is computed again
            if rec.get("status") == "ok" or not retry_failed:
                done[c.key] = rec
    return done


def run_sweep(spec: "str | os.PathLike | dict | SweepSpec", out: str | os.PathLike, *, scheduler: str | None = None, workers: int = 2,
              processes: bool = True, retry_failed: bool = True, max_cases: int | None = None,
              progress: bool = True, runner: Callable | None = None) -> SweepOutcome:
    """Run a sweep on Dask, storing each case as it finishes, and write the gathered Dataset.

    Parameters
    ----------
    spec : str, pathlib.Path, dict or SweepSpec
        The sweep spec (see the module docstring).
    out : str or pathlib.Path
        netCDF file to write; per-case records go to ``<out>.parts/``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); default a
        ``LocalCluster`` started for this sweep and closed after it.
    workers : int
        Worker processes of the local cluster (one thread each).
    processes : bool
        Local cluster of processes (True) or of threads in this process (False: faster to
        start, for tests of small sweeps).
    retry_failed : bool
        Compute again the cases stored as failed by an earlier run.
    max_cases : int, optional
        Stop after this many cases computed in this run (the rest stay to a later run); the
        Dataset is still written, with the missing cases marked ``"not run"``.
    progress : bool
        Show a progress bar with the counts of cases done, failed and left.
    runner : callable, optional
        ``runner(base, overrides, seed) -> summary dict`` run for each case, picklable (a
        module-level function); default :func:`run_case` (load the scenario and simulate).

    Returns
    -------
    SweepOutcome
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if max_cases is not None and (isinstance(max_cases, bool) or not isinstance(max_cases, int)
                                  or max_cases < 0):
        raise ValueError(f"max_cases must be an integer >= 0 or None, got {max_cases!r}")
    if scheduler is not None and not isinstance(scheduler, str):
        raise TypeError(f"scheduler must be an address string, got {scheduler!r}")
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    runner = run_case if runner is None else runner
    if not callable(runner):
        raise TypeError(f"runner must be callable, got {runner!r}")
    out = check_sweep_out(out)
    if runner is run_case:
        _validate_keys(spec, parallel=workers if scheduler is None else 1)
    if scheduler is not None:
        check_scheduler(scheduler)
    parts = parts_dir(out)
    parts.mkdir(parents=True, exist_ok=True)
    version = code_version()
    cases = spec.cases(version)
    stored = _stored(parts, cases, retry_failed)
    todo = [c for c in cases if c.key not in stored]
    if max_cases is not None:
        todo = todo[:max_cases]
    computed = failed_now = 0
    if todo:
        computed, failed_now = _run_cases(spec, todo, parts, stored, scheduler, workers,
                                          processes, progress, runner, total=len(cases))
    ds = assemble(spec, parts, version=version)
    _write_netcdf(ds, out)
    n_failed = int(np.sum(ds["status"].values == "error"))
    complete = bool(np.all(ds["status"].values != "not run"))
    return SweepOutcome(ds, out, parts, len(cases), computed, len(stored), n_failed, complete)


def check_sweep_out(out: str | os.PathLike, *, what: str = "out") -> Path:
    """Check the output of a sweep before any work.

    Parameters
    ----------
    out : str or pathlib.Path
        The netCDF file to write (``.nc``). It must not be a folder and its folder must be
        writable (:func:`analysis.files.check_output_dir`); if it exists it must be the result
        of a sweep (its ``<out>.parts/`` folder beside it: the sweep resumes and rewrites it),
        never another file.
    what : str
        How the path is named in messages (``"--out"`` on the command line).

    Returns
    -------
    pathlib.Path
        The absolute path.

    Raises
    ------
    analysis.files.OutputPathError
        A ``ValueError`` saying what is wrong.
    """
    from analysis.files import OutputPathError

    if not isinstance(out, (str, os.PathLike)) or not str(out).endswith(".nc"):
        raise OutputPathError(f"{what} must be a netCDF path ending in .nc, got {str(out)!r}")
    path = check_output_dir(out, kind="file", what=what)
    parts = parts_dir(path)
    if parts.exists() and not parts.is_dir():
        raise OutputPathError(f"{what} {out}: {parts} (the sweep's records) is a file, not a folder")
    if path.exists() and not parts.is_dir():
        raise OutputPathError(f"{what} {out} exists and is not the result of a sweep (no "
                              f"{parts.name}/ beside it); remove it or choose another path")
    return path


def check_scheduler(address: str, *, timeout: float = 3.0) -> None:
    """Check that a Dask scheduler answers at ``address``, quickly, before any work.

    Parameters
    ----------
    address : str
        ``tcp://host:port`` (or ``host:port``; port 8786 if omitted). Other protocols are not
        probed here (the client's own connection timeout applies).
    timeout : float
        Seconds to wait for the connection.

    Raises
    ------
    ValueError
        One line naming the address, what happened and what to do.
    """
    import socket

    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"--scheduler must be an address such as tcp://127.0.0.1:8786, got {address!r}")
    rest = address.strip()
    if "://" in rest:
        proto, rest = rest.split("://", 1)
        if proto != "tcp":
            return
    host, _, port = rest.rpartition(":") if ":" in rest else (rest, "", "8786")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--scheduler {address}: expected tcp://HOST:PORT, the port is {port!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise ValueError(
            f"--scheduler {address}: no Dask scheduler reachable ({reason} within {timeout:g} s); "
            "start one (`dask scheduler`) or leave out --scheduler for a local cluster"
        ) from None


def _validate_keys(spec: SweepSpec, parallel: int = 1) -> None:
    # Unknown keys and malformed base files are user errors: raise before any work. Values
    # that a scenario rejects are case failures, recorded (e.g. a negative sensing range).
    from platoon.config import load_scenario

    first = {**spec.overrides}
    first.update({k: v[0] for k, v in spec.grid.items()})
    first.update({k: v[0] for k, v in spec.samples.items()})
    from platoon.memory import check_memory

    try:
        config = load_scenario(spec.base, overrides=first)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{spec.source}: the first case does not load: {exc}") from None
    check_memory(config, parallel=parallel)  # the local workers run cases side by side


def _run_cases(spec, todo, parts, stored, scheduler, workers, processes, progress, runner, *,
               total):
    from distributed import Client, LocalCluster, as_completed

    from platoon.parallel import close_dask

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                               dashboard_address=":0", silence_logs=40)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except Exception as exc:  # noqa: BLE001 - any failure to connect is one line
            raise ValueError(f"--scheduler {scheduler}: cannot connect a Dask client "
                             f"({type(exc).__name__}: {str(exc)[:200]})") from None
    bar = None
    n_failed_before = sum(1 for r in stored.values() if r.get("status") == "error")
    done = len(stored)
    failed = n_failed_before
    computed = failed_now = 0
    try:
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, initial=done, desc="sweep", unit="case")
            bar.set_postfix(done=done, failed=failed, left=total - done)
        futures = {
            client.submit(_execute, runner, c, spec.base, pure=False, key=f"case-{c.key}"): c
            for c in todo
        }
        for fut in as_completed(futures):
            case = futures[fut]
            try:
                record = fut.result()
            except Exception as exc:  # the worker died or the task could not run
                record = {"key": case.key, "index": list(case.index), "params": case.params,
                          "seed": case.seed, "base": spec.base, "status": "error",
                          "metrics": None, "error": f"{type(exc).__name__}: {exc}",
                          "traceback": traceback.format_exc()}
            record["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
            write_json_atomic(parts / f"{case.key}.json", record, default=_json_default)
            computed += 1
            done += 1
            if record["status"] != "ok":
                failed += 1
                failed_now += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(done=done, failed=failed, left=total - done)
    finally:
        if bar is not None:
            bar.close()
        close_dask(client, cluster)
    return computed, failed_now


def assemble(spec: SweepSpec, parts: str | os.PathLike, *, version: str | None = None) -> "xarray.Dataset":  # noqa: F821
    """Gather the stored records of a spec's cases into one Dataset.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    parts : str or pathlib.Path
        Folder of the per-case records.
    version : str, optional
        Code version of the case keys; default :func:`code_version` now.

    Returns
    -------
    xarray.Dataset
        Dimensions :attr:`SweepSpec.dims` (and ``agent`` for the per-agent metrics);
        coordinates the swept values (Monte Carlo values as variables along ``sample``); one
        variable per metric (NaN where a case failed or did not run), ``status`` (``"ok"``,
        ``"error"``, ``"not run"``), ``error`` (message, empty when ok) and ``traceback``.
    """
    import xarray as xr

    parts = Path(parts)
    version = code_version() if version is None else version
    cases = spec.cases(version)
    shape = spec.shape
    records = {}
    for c in cases:
        p = parts / f"{c.key}.json"
        if p.is_file():
            try:
                records[c.key] = json.loads(p.read_text())
            except (OSError, json.JSONDecodeError):
                pass
    n_agents = max(
        [len(r["metrics"]["agents"]["platoon"]) for r in records.values()
         if r.get("status") == "ok" and r.get("metrics")] or [0]
    )
    scal = {m: np.full(shape, np.nan) for m in spec.metrics}
    per_agent = {m: np.full(shape + (n_agents,), np.nan) for m in AGENT_METRICS}
    a_platoon = np.full(shape + (n_agents,), -1, dtype=np.int64)
    a_index = np.full(shape + (n_agents,), -1, dtype=np.int64)
    status = np.full(shape, "not run", dtype=object)
    error = np.full(shape, "", dtype=object)
    tb = np.full(shape, "", dtype=object)
    for c in cases:
        r = records.get(c.key)
        if r is None:
            continue
        status[c.index] = r.get("status", "error")
        error[c.index] = r.get("error", "") or ""
        tb[c.index] = r.get("traceback", "") or ""
        if r.get("status") == "ok":
            m = r["metrics"]
            for k in spec.metrics:
                scal[k][c.index] = m.get(k, np.nan)
            na = len(m["agents"]["platoon"])
            for k in AGENT_METRICS:
                per_agent[k][c.index][:na] = m["agents"][k]
            a_platoon[c.index][:na] = m["agents"]["platoon"]
            a_index[c.index][:na] = m["agents"]["index"]
    dims = spec.dims
    data_vars = {}
    for k in spec.metrics:
        data_vars[k] = (dims, scal[k], {"units": METRICS[k][1], "description": METRICS[k][0]})
    adims = dims + ("agent",)
    for k, (src, unit) in AGENT_METRICS.items():
        data_vars[k] = (adims, per_agent[k], {"units": unit, "description": f"summary agents[].{src}"})
    data_vars["agent_platoon"] = (adims, a_platoon, {"description": "platoon of the agent slot, -1 padding"})
    data_vars["agent_index"] = (adims, a_index, {"description": "index in its platoon, -1 padding"})
    data_vars["status"] = (dims, status.astype(str))
    data_vars["error"] = (dims, error.astype(str))
    data_vars["traceback"] = (dims, tb.astype(str))
    coords = {k: list(v) for k, v in spec.grid.items()}
    if spec.samples:
        coords["sample"] = np.arange(shape[len(spec.grid)])
        for k, vals in spec.samples.items():
            coords[k] = ("sample", list(vals))
    coords["seed"] = [(-1 if s is None else s) for s in spec.seeds]
    coords["agent"] = np.arange(n_agents)
    ds = xr.Dataset(data_vars, coords=coords)
    ds["seed"].attrs["description"] = "simulation seed (-1: the base scenario's own seed)"
    ds.attrs.update({
        "title": "platoon sweep",
        "base": spec.base,
        "overrides": json.dumps(spec.overrides, sort_keys=True, default=str),
        "code_version": version,
        "cases": len(cases),
        "source": spec.source,
    })
    return ds


def _write_netcdf(ds, out: Path) -> None:
    with atomic_path(out) as tmp:
        ds.to_netcdf(tmp)
