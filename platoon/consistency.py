"""Estimator consistency over seeded Monte Carlo runs: ANEES against its chi-square band.

A filter is consistent when its covariance ``P`` is the error it makes. Over ``N`` independent
runs of a scenario (seeds ``seed, seed + 1, ..., seed + N - 1``, the same seeds for every
estimator kind, so the kinds are compared on the same truths and noises), at every update time
``t`` and for every agent ``k``::

    ANEES_k(t) = 1/N sum_r e_r^T P_xy,r^-1 e_r        (e: x-y error, 2 degrees of freedom)

For a consistent filter ``N ANEES_k(t)`` is chi-square with ``2N`` degrees of freedom, so
``ANEES_k(t)`` lies with probability 0.95 inside the two-sided band
``[chi2.ppf(0.025, 2N) / N, chi2.ppf(0.975, 2N) / N]`` (:func:`platoon.metrics.chi2_mean_bounds`).
:func:`find_consistency` reports, per kind and agent, the time mean of ``ANEES_k(t)``, the share
of update times (after the first :data:`SETTLE_S` seconds, while the initial errors of the
scenario decay) at which it lies in the band, and the x-y RMSE; and, per measurement kind, the
NIS per degree of freedom (1 for a consistent filter), pooled over runs and estimators.

The runs are independent simulations (:func:`platoon.simulate.simulate`); they run in this
process, or on Dask (a ``LocalCluster`` or an existing scheduler), the engine of
:mod:`platoon.sweep`. Nothing here plots: :func:`platoon.plotting.plot_consistency` draws the
returned Dataset.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["KINDS", "PREDICTIONS", "DEFAULT_KINDS", "SETTLE_S", "MEASUREMENT_KINDS",
           "consistency_band", "find_consistency", "check_consistency_inputs",
           "consistency_summary", "write_consistency", "run_case",
           "assemble_consistency"]

#: Estimator kinds (``estimator.kind``) a comparison may name. A name may carry the prediction
#: after a slash, ``KIND/PREDICTION`` (``estimator.prediction``, e.g. ``"ekf/euler"``, the
#: paper's filter: Eq. 2's Euler substeps); a bare kind runs with the scenario's prediction.
KINDS = ("ekf", "oc-ekf", "invariant")

#: Predictions (``estimator.prediction``) a ``KIND/PREDICTION`` name may carry.
PREDICTIONS = ("exact", "euler")

#: What a comparison runs by default: the paper's filter beside the three kinds.
DEFAULT_KINDS = ("ekf/euler", "ekf", "oc-ekf", "invariant")

#: Measurement kinds whose NIS is reported when the results record them.
MEASUREMENT_KINDS = ("gps", "alt", "radar", "radar2d", "landmark")

#: Update times before this (s) are left out of ``fraction_in_band`` (initial transient).
SETTLE_S = 10.0

#: Degrees of freedom of the x-y NEES.
DOF = 2


def consistency_band(runs: int, dof: int = DOF, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square band of an average NEES over ``runs`` runs.

    Parameters
    ----------
    runs : int
        Number ``N`` of independent runs averaged (>= 1).
    dof : int
        Degrees of freedom of each NEES (2 for x-y).
    probability : float
        Coverage of the band, in (0, 1).

    Returns
    -------
    (float, float)
        ``chi2.ppf((1 - p) / 2, dof N) / N`` and ``chi2.ppf((1 + p) / 2, dof N) / N``
        (dimensionless; the band of ANEES, whose mean is ``dof``).
    """
    from platoon.metrics import chi2_mean_bounds

    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ValueError(f"runs must be an integer >= 1, got {runs!r}")
    if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)) or dof < 1:
        raise ValueError(f"dof must be an integer >= 1, got {dof!r}")
    if not (isinstance(probability, (int, float)) and 0.0 < probability < 1.0):
        raise ValueError(f"probability must be in (0, 1), got {probability!r}")
    return chi2_mean_bounds(int(dof), int(runs), float(probability))


def _kind_overrides(kind: str, overrides: dict) -> dict:
    out = dict(overrides)
    name, _, prediction = kind.partition("/")
    out["estimator.kind"] = name
    if prediction:
        out["estimator.prediction"] = prediction
    return out


def _valid_kind(kind: str) -> bool:
    name, slash, prediction = kind.partition("/")
    return name in KINDS and (not slash or prediction in PREDICTIONS)


def run_case(scenario: str, overrides: dict, seed: int) -> dict:
    """One run of a scenario, reduced to what the consistency statistics need.

    Parameters
    ----------
    scenario : str
        Shipped scenario name or TOML path.
    overrides : dict
        Dotted key -> value (the estimator kind among them).
    seed : int
        Seed of the run.

    Returns
    -------
    dict
        ``nees`` (n_upd, A) x-y NEES at the update times of the A active agents; ``err2`` (A,)
        time mean of the squared x-y error (m^2) over all steps; ``nis`` measurement kind ->
        (n_upd,) NIS summed over estimators and ``dof`` kind -> (n_upd,) degrees of freedom
        summed the same way; ``update_time`` (n_upd,) s; ``platoon``, ``slot`` (A,).
    """
    from platoon.config import load_scenario
    from platoon.simulate import simulate

    config = load_scenario(scenario, overrides)
    ds = simulate(config, seed=int(seed)).dataset
    dt = float(ds.attrs["dt_s"])
    t_upd = ds.update_time.values
    idx = np.rint(t_upd / dt).astype(int)
    active = ds.active.values.astype(bool)
    bb, kk = np.nonzero(active)
    nees = ds.nees_xy.values[idx][:, bb, kk]
    e = ds.x_true.values[..., :2] - ds.x_est.values[..., :2]
    err2 = (e**2).sum(-1)[:, bb, kk].mean(axis=0)
    nis, dof = {}, {}
    for m in MEASUREMENT_KINDS:
        if f"nis_{m}" in ds and f"dof_{m}" in ds:
            d = ds[f"dof_{m}"].values.astype(float)
            v = np.where(d > 0, ds[f"nis_{m}"].values, 0.0)
            nis[m] = np.nansum(v, axis=1)
            dof[m] = d.sum(axis=1)
    if not nis:  # results without per-kind NIS: all rows together
        d = ds.nis_dof.values.astype(float)
        nis["all"] = np.nansum(np.where(d > 0, ds.nis.values, 0.0), axis=1)
        dof["all"] = d.sum(axis=1)
    return {"nees": nees, "err2": err2, "nis": nis, "dof": dof, "update_time": t_upd,
            "platoon": bb, "slot": kk}


def check_consistency_inputs(scenario: str, *, runs: int, seed: int = 0,
                             kinds: Sequence[str] | str | None = None, overrides: dict | None = None):
    """Check the inputs of :func:`find_consistency` without running anything.

    The command line calls it before it prepares ``--out``, so a refused run creates nothing.

    Parameters
    ----------
    scenario, runs, seed, kinds, overrides
        As for :func:`find_consistency`.

    Raises
    ------
    ValueError
        The first bad input, in one line (a bad override names the key).
    """
    _check_inputs(scenario, runs, seed, kinds, overrides)


def _check_inputs(scenario, runs, seed, kinds, overrides):
    from analysis.checks import check_seed
    from platoon.config import load_scenario

    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 2:
        raise ValueError(f"runs must be an integer >= 2 (an average over runs needs two), got {runs!r}")
    seed = check_seed(seed)
    check_seed(seed + runs - 1, f"the last run's seed (seed + runs - 1 = {seed} + {runs} - 1)")
    if kinds is None:
        kinds = DEFAULT_KINDS
    if isinstance(kinds, str):
        kinds = tuple(k.strip() for k in kinds.split(","))
    kinds = tuple(kinds)
    if not kinds:
        raise ValueError(f"kinds must name at least one of {', '.join(KINDS)}")
    bad = [k for k in kinds if not _valid_kind(k)]
    if bad:
        raise ValueError(f"unknown estimator kind {bad[0]!r}; expected one of {', '.join(KINDS)}, "
                         f"optionally with a prediction ({'/'.join(PREDICTIONS)}) after a slash, "
                         f"e.g. ekf/euler")
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"kinds must not repeat, got {', '.join(kinds)}")
    overrides = dict(overrides or {})
    if "estimator.kind" in overrides:
        raise ValueError("estimator.kind is set by kinds, not by an override")
    if "estimator.prediction" in overrides and any("/" in k for k in kinds):
        raise ValueError("estimator.prediction is set both by an override and by a KIND/PREDICTION name")
    # Every kind's scenario must load (a bad --set is one line before any run).
    configs = {k: load_scenario(scenario, _kind_overrides(k, overrides)) for k in kinds}
    base = load_scenario(scenario, overrides)
    return int(runs), int(seed), kinds, overrides, configs, base


def find_consistency(scenario: str, *, runs: int, seed: int = 0,
                     kinds: Sequence[str] | str | None = None, overrides: dict | None = None,
                     workers: int | None = None, scheduler: str | None = None,
                     processes: bool = True, progress: bool = False,
                     probability: float = 0.95, settle_s: float = SETTLE_S) -> xr.Dataset:
    """Seeded Monte Carlo consistency of one or more estimator kinds on a scenario.

    Parameters
    ----------
    scenario : str
        Shipped scenario name or TOML path (:func:`platoon.config.load_scenario`).
    runs : int
        Number ``N`` of runs per kind (>= 2).
    seed : int
        Seed of the first run; run ``r`` has seed ``seed + r`` for every kind.
    kinds : sequence of str or str, optional
        Estimator kinds (``estimator.kind``) among :data:`KINDS`, each optionally
        ``KIND/PREDICTION`` (``"ekf/euler"``: the paper's filter); a comma-separated string is
        accepted; default :data:`DEFAULT_KINDS`.
    overrides : dict, optional
        Dotted scenario keys -> values applied to every run (not ``estimator.kind``).
    workers : int, optional
        Run on a Dask ``LocalCluster`` of this many workers (default: in this process).
    scheduler : str, optional
        Address of an existing Dask scheduler (excludes ``workers``).
    processes : bool
        Worker processes (True) or threads of this process (False) for the local cluster.
    progress : bool
        A tqdm progress bar on stderr.
    probability : float
        Coverage of the chi-square band, in (0, 1).
    settle_s : float
        Update times before this (s) are left out of ``fraction_in_band``.

    Returns
    -------
    xarray.Dataset
        Dimensions ``kind``, ``update_time`` (s), ``agent`` (active agents, numbered over the
        platoons; coordinates ``platoon`` and ``slot``), ``measurement``. Variables ``anees``
        (kind, update_time, agent), ``anees_mean``, ``fraction_in_band``, ``rmse_xy`` (m)
        (kind, agent), ``nis_per_dof`` (kind, measurement, update_time), ``nis_mean_per_dof``
        (kind, measurement). Attributes: ``scenario``, ``runs``, ``seed``, ``dof``, ``band_lo``,
        ``band_hi``, ``probability``, ``settle_s``, ``default_kind``, ``overrides`` (JSON).
    """
    runs, seed, kinds, overrides, _, base = _check_inputs(scenario, runs, seed, kinds, overrides)
    if workers is not None and scheduler is not None:
        raise ValueError("give workers or scheduler, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if not (isinstance(settle_s, (int, float)) and math.isfinite(settle_s) and settle_s >= 0):
        raise ValueError(f"settle_s must be a number of seconds >= 0, got {settle_s!r}")
    consistency_band(runs, DOF, probability)  # checks the probability before any run
    tasks = [(k, r) for k in kinds for r in range(runs)]
    args = {(k, r): (scenario, _kind_overrides(k, overrides), seed + r) for k, r in tasks}
    results = _run_all(args, workers, scheduler, processes, progress)
    ds = assemble_consistency({k: [results[(k, r)] for r in range(runs)] for k in kinds},
                              probability=probability, settle_s=settle_s)
    ds.attrs.update(scenario=base.name, seed=seed,
                    default_kind=str(getattr(base.estimator, "kind", "ekf")),
                    overrides=json.dumps(overrides, default=str))
    return ds


def assemble_consistency(records: dict, *, probability: float = 0.95,
                         settle_s: float = SETTLE_S) -> xr.Dataset:
    """Run-averaged statistics of the records of :func:`run_case`, per kind.

    Parameters
    ----------
    records : dict of str to list of dict
        Kind -> one record per run (as :func:`run_case` returns: ``nees (T, A)``, ``err2 (A,)``
        m^2, ``nis``/``dof`` measurement -> ``(T,)``, ``update_time (T,)`` s, ``platoon``,
        ``slot (A,)``), the same number of runs and update times for every kind.
    probability : float
        Coverage of the chi-square band, in (0, 1).
    settle_s : float
        Update times before this (s) are left out of ``fraction_in_band``.

    Returns
    -------
    xarray.Dataset
        As :func:`find_consistency` (attributes ``runs``, ``dof``, ``band_lo``, ``band_hi``,
        ``probability``, ``settle_s``).
    """
    import xarray as xr

    kinds = list(records)
    if not kinds:
        raise ValueError("records must hold at least one kind")
    runs = len(records[kinds[0]])
    if runs < 2 or any(len(v) != runs for v in records.values()):
        raise ValueError(f"every kind needs the same number (>= 2) of runs, got "
                         f"{ {k: len(v) for k, v in records.items()} }")
    lo, hi = consistency_band(runs, DOF, probability)
    first = records[kinds[0]][0]
    t_upd = np.asarray(first["update_time"], float)
    A = first["nees"].shape[1]
    order = MEASUREMENT_KINDS + ("all",)
    measurements = sorted({m for rs in records.values() for res in rs for m in res["nis"]},
                          key=lambda m: order.index(m) if m in order else len(order))
    K, T, M = len(kinds), t_upd.size, len(measurements)
    anees = np.empty((K, T, A))
    rmse = np.empty((K, A))
    nis_t = np.full((K, M, T), np.nan)
    nis_mean = np.full((K, M), np.nan)
    for ki, k in enumerate(kinds):
        rs = records[k]
        anees[ki] = np.mean([res["nees"] for res in rs], axis=0)
        rmse[ki] = np.sqrt(np.mean([res["err2"] for res in rs], axis=0))
        for mi, m in enumerate(measurements):
            s = sum(np.asarray(res["nis"].get(m, np.zeros(T)), float) for res in rs)
            d = sum(np.asarray(res["dof"].get(m, np.zeros(T)), float) for res in rs)
            nis_t[ki, mi] = np.where(d > 0, s / np.where(d > 0, d, 1.0), np.nan)
            if d.sum() > 0:
                nis_mean[ki, mi] = s.sum() / d.sum()
    # Measurement kinds no run used (e.g. landmarks in a flight scenario) are left out.
    used = np.isfinite(nis_mean).any(axis=0)
    measurements = [m for m, u in zip(measurements, used) if u]
    nis_t, nis_mean = nis_t[:, used], nis_mean[:, used]
    late = t_upd >= settle_s
    in_band = (anees >= lo) & (anees <= hi)
    frac = in_band[:, late].mean(axis=1) if late.any() else np.full((K, A), np.nan)

    def var(data, dims, units, long_name):
        return (dims, data, {"units": units, "long_name": long_name})

    return xr.Dataset(
        {
            "anees": var(anees, ("kind", "update_time", "agent"), "1",
                         f"x-y NEES averaged over {runs} runs (ANEES, 2 dof)"),
            "anees_mean": var(anees.mean(axis=1), ("kind", "agent"), "1", "time mean of the ANEES"),
            "fraction_in_band": var(frac, ("kind", "agent"), "1",
                                    f"share of update times after {settle_s:g} s with the ANEES in the band"),
            "rmse_xy": var(rmse, ("kind", "agent"), "m", "x-y position RMSE over all runs and steps"),
            "nis_per_dof": var(nis_t, ("kind", "measurement", "update_time"), "1",
                               "NIS per degree of freedom, pooled over runs and estimators"),
            "nis_mean_per_dof": var(nis_mean, ("kind", "measurement"), "1",
                                    "NIS per degree of freedom over the whole run"),
        },
        coords={
            "kind": kinds,
            "update_time": ("update_time", t_upd, {"units": "s"}),
            "agent": np.arange(A),
            "platoon": ("agent", np.asarray(first["platoon"])),
            "slot": ("agent", np.asarray(first["slot"])),
            "measurement": measurements,
        },
        attrs={
            "scenario": "", "runs": runs, "seed": 0, "dof": DOF, "band_lo": lo, "band_hi": hi,
            "probability": float(probability), "settle_s": float(settle_s), "default_kind": "ekf",
            "overrides": "{}",
        },
    )


def _run_all(args: dict, workers, scheduler, processes, progress) -> dict:
    """Run every case, in this process or on Dask; a progress bar when asked."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(args), desc="consistency", unit="run")
    out = {}
    try:
        if workers is None and scheduler is None:
            for key, a in args.items():
                out[key] = run_case(*a)
                if bar is not None:
                    bar.update(1)
            return out
        from distributed import Client, LocalCluster, as_completed

        from platoon.parallel import close_dask

        cluster = None
        if scheduler is None:
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=processes,
                                   dashboard_address=":0", silence_logs=40)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="5s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ValueError(f"cannot reach the Dask scheduler {scheduler!r} "
                                 f"({type(exc).__name__}); start one or use --workers") from None
        try:
            futures = {client.submit(run_case, *a, pure=False): key for key, a in args.items()}
            for fut in as_completed(futures):
                out[futures[fut]] = fut.result()
                if bar is not None:
                    bar.update(1)
        finally:
            close_dask(client, cluster)
        return out
    finally:
        if bar is not None:
            bar.close()


def consistency_summary(ds: xr.Dataset) -> dict:
    """The JSON report of a consistency Dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        As returned by :func:`find_consistency`.

    Returns
    -------
    dict
        ``{"scenario", "runs", "seed", "dof", "band": [lo, hi], "default_kind", "kinds":
        {KIND: {"agents": [{"index", "anees", "fraction_in_band", "rmse_xy_m"}],
        "nis_mean_per_dof": {MEASUREMENT: value}}}}``; ``anees`` is the time mean of the
        run-averaged x-y NEES, ``rmse_xy_m`` in m.
    """
    def num(v):
        v = float(v)
        return v if math.isfinite(v) else None

    kinds = {}
    for k in ds.kind.values:
        sel = ds.sel(kind=k)
        kinds[str(k)] = {
            "agents": [
                {"index": int(a), "platoon": int(sel.platoon.values[i]), "slot": int(sel.slot.values[i]),
                 "anees": num(sel.anees_mean.values[i]),
                 "fraction_in_band": num(sel.fraction_in_band.values[i]),
                 "rmse_xy_m": num(sel.rmse_xy.values[i])}
                for i, a in enumerate(ds.agent.values)
            ],
            "nis_mean_per_dof": {str(m): num(sel.nis_mean_per_dof.sel(measurement=m))
                                 for m in ds.measurement.values},
        }
    a = ds.attrs
    return {"scenario": a["scenario"], "runs": int(a["runs"]), "seed": int(a["seed"]),
            "dof": int(a["dof"]), "band": [float(a["band_lo"]), float(a["band_hi"])],
            "default_kind": a["default_kind"], "overrides": json.loads(a.get("overrides", "{}")),
            "kinds": kinds}


def write_consistency(ds: xr.Dataset, out: str | Path) -> dict:
    """Write ``consistency.nc`` and ``consistency.json`` into a folder (atomically).

    Parameters
    ----------
    ds : xarray.Dataset
        As returned by :func:`find_consistency`.
    out : str or pathlib.Path
        Output folder (created).

    Returns
    -------
    dict
        The summary written (:func:`consistency_summary`).
    """
    from analysis.files import atomic_path, write_json_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = consistency_summary(ds)
    with atomic_path(out / "consistency.nc") as tmp:
        ds.to_netcdf(tmp)
    write_json_atomic(out / "consistency.json", summary, indent=2)
    return summary
