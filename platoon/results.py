"""Results of a run: an ``xarray.Dataset`` with provenance, its summary, netCDF round trip.

Dimensions: ``time`` (s), ``platoon``, ``agent`` (slot index, 0 = leader), ``state``
(``px, py, pz, psi``), ``update_time`` (s, the EKF updates) and ``estimator``. Every variable
carries ``units`` and ``long_name`` attributes; angles are radians. Variances are named
``variance_*`` (m^2) and standard deviations ``sigma_*`` (m), so neither can be mistaken for the
other. Provenance attributes: ``scenario_json``, ``scenario_toml``, ``seed``, ``versions``
(JSON), ``functions_key``, ``wall_time_s``, ``collisions`` (JSON), ``monitors`` (JSON).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["SimulationResult", "StreamedResult", "SummaryAccumulator", "load_result", "open_chunks",
           "chunk_files", "build_dataset", "run_attrs", "SUMMARY_KEYS", "AGENT_KEYS"]

#: Keys every ``summary()`` (and ``summary.json``) holds.
SUMMARY_KEYS = ("scenario", "seed", "n_agents", "duration_s", "wall_time_s", "real_time_factor",
                "collisions", "min_separation_m", "agents")
#: Keys of each entry of ``summary()["agents"]``.
AGENT_KEYS = ("platoon", "index", "rmse_x_m", "rmse_y_m", "max_sigma_x_m", "max_sigma_y_m",
              "nees_xy_mean")


def _versions() -> dict:
    import casadi
    import numpy
    import xarray

    import platoon

    return {"platoon": platoon.__version__, "numpy": numpy.__version__,
            "casadi": casadi.__version__, "xarray": xarray.__version__}


class SimulationResult:
    """A finished run.

    Parameters
    ----------
    dataset : xarray.Dataset
        The labelled arrays (see the module docstring).

    Attributes
    ----------
    dataset : xarray.Dataset
    """

    def __init__(self, dataset):
        self.dataset = dataset
        self._config = None

    # ---- construction ------------------------------------------------------------------------

    @classmethod
    def from_records(cls, config, rec, *, seed, paths, active, collisions, wall_time_s, monitors,
                     functions_key):
        """Assemble the dataset from the preallocated records of :func:`platoon.simulate.simulate`."""
        T1 = rec["x_true"].shape[0]
        dt = config.dt_s
        upd_every = int(round(config.estimator.update_interval_s / dt))
        n_upd = rec["nis"].shape[0]
        attrs = run_attrs(config, seed=seed, functions_key=functions_key)
        attrs.update(wall_time_s=float(wall_time_s), collisions=json.dumps(collisions),
                     monitors=json.dumps(monitors, default=_json_default))
        ds = build_dataset(config, rec, time_s=np.arange(T1) * dt,
                           update_time_s=(np.arange(n_upd) + 1) * upd_every * dt, paths=paths,
                           active=active, attrs=attrs)
        return cls(ds)

    # ---- access ------------------------------------------------------------------------------

    @property
    def config(self):
        """The :class:`platoon.config.ScenarioConfig` of the run (from the provenance)."""
        if self._config is None:
            from platoon.config import scenario_from_dict

            self._config = scenario_from_dict(json.loads(self.dataset.attrs["scenario_json"]),
                                              where=f"result of {self.dataset.attrs['scenario']}")
        return self._config

    @property
    def collisions(self) -> list:
        """Agent pairs that came closer than the collision distance, with the first time."""
        return json.loads(self.dataset.attrs["collisions"])

    @property
    def monitors(self) -> list:
        """Reports of the monitors."""
        return json.loads(self.dataset.attrs["monitors"])

    def paths(self):
        """The path object of each platoon."""
        return [p.path.build() for p in self.config.platoons]

    def errors(self):
        """Estimation errors ``x_est - x_true`` of px and py: DataArray (time, platoon, agent, state)."""
        ds = self.dataset
        return (ds.x_est - ds.x_true).sel(state=["px", "py"])

    def summary(self) -> dict:
        """The ``summary.json`` content.

        Returns
        -------
        dict
            ``scenario``, ``seed``, ``n_agents``, ``duration_s``, ``wall_time_s``,
            ``real_time_factor``, ``collisions`` (int, agent pairs), ``collision_events``
            (list), ``min_separation_m``, ``nis_mean``, ``nis_dof_mean``, ``functions_key``,
            ``feedback``, ``estimator_kind``, ``estimator_prediction``, ``gated_rows``
            (measurements rejected by the chi-square gate over the run, per kind) and
            ``agents``: one entry per active agent with ``platoon``, ``index``, ``rmse_x_m``,
            ``rmse_y_m``, ``max_sigma_x_m``, ``max_sigma_y_m``, ``nees_xy_mean``,
            ``path_rms_m`` (RMS cross-track error of the truth), ``max_variance_x_m2``,
            ``max_variance_y_m2``; above :attr:`SummaryAccumulator.MAX_LISTED_AGENTS` agents
            only the worst ones, with ``platoons`` and ``percentiles``.
        """
        ds = self.dataset
        acc = SummaryAccumulator(ds.active.values.astype(bool))
        acc.add(ds)
        return acc.summary(ds.attrs, collisions=self.collisions, wall_time_s=float(ds.attrs["wall_time_s"]))

    def to_netcdf(self, path: str | os.PathLike) -> Path:
        """Write the dataset as netCDF, atomically (a temporary file renamed into place).

        Parameters
        ----------
        path : str or pathlib.Path
            Output file.

        Returns
        -------
        pathlib.Path
        """
        from analysis.files import atomic_path

        path = Path(path)
        with atomic_path(path) as tmp:  # nothing half-written, no temporary left on failure
            self.dataset.to_netcdf(tmp, engine="netcdf4")
        return path

    def plot(self, *, ax=None, **kwargs):
        """Trajectories (:func:`platoon.plotting.plot_trajectories`).

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
        **kwargs
            Passed on.

        Returns
        -------
        matplotlib.axes.Axes
        """
        from platoon.plotting import plot_trajectories

        return plot_trajectories(self, ax=ax, **kwargs)


def run_attrs(config, *, seed, functions_key) -> dict:
    """Provenance attributes of a run's dataset (scenario, seed, versions, estimator).

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
    seed : int
    functions_key : str
        Key of the generated functions.

    Returns
    -------
    dict
    """
    return {
        "scenario": config.name,
        "scenario_json": config.to_json(),
        "scenario_toml": config.to_toml(),
        "seed": int(seed),
        "versions": json.dumps(_versions()),
        "functions_key": functions_key,
        "duration_s": float(config.duration_s),
        "dt_s": float(config.dt_s),
        "n_agents": int(config.n_agents),
        "collision_distance_m": float(config.collision_distance_m),
        "feedback": config.estimator.feedback,
        "estimator_kind": config.estimator.kind,
        "estimator_prediction": config.estimator.prediction,
        "gate_probability": str(config.estimator.gate_probability),
    }


def build_dataset(config, rec, *, time_s, update_time_s, paths, active, attrs, platoon_ids=None):
    """The labelled dataset of completed records (a whole run, or one chunk of a streamed one).

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
    rec : dict of numpy.ndarray
        Completed records (:func:`platoon.simulate._finish_records`), time first.
    time_s : numpy.ndarray, shape (T,)
        Times of the records (s).
    update_time_s : numpy.ndarray, shape (U,)
        Times of the estimator updates they hold (s).
    paths : list of platoon.paths.Path
        One per platoon.
    active : numpy.ndarray of bool, shape (B, n)
    attrs : dict
        Dataset attributes (:func:`run_attrs` plus the run's own).
    platoon_ids : numpy.ndarray of int, shape (B,), optional
        The platoons' indices in the whole fleet (a shard's), for the ``platoon`` coordinate
        (and ``estimator``, one per platoon); default ``0 .. B - 1``.

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr

    from platoon import metrics

    B, n = active.shape
    pid = np.arange(B) if platoon_ids is None else np.asarray(platoon_ids, np.int64)
    s, cross, heading = metrics.path_errors(paths, rec["x_true"][..., :2], active)
    along_var, cross_var = metrics.path_frame_variance(
        rec["variance_px"], rec["variance_py"], rec["covariance_pxpy"], heading)
    P = metrics.p_max(rec["variance_px"], rec["variance_py"], active)
    D = ("time", "platoon", "agent")

    def var(data, dims, units, long_name):
        return (dims, data, {"units": units, "long_name": long_name})

    return xr.Dataset(
        {
            "x_true": var(rec["x_true"], D + ("state",), "m, m, m, rad", "true state"),
            "x_est": var(rec["x_est"], D + ("state",), "m, m, m, rad", "estimated state (EKF)"),
            "v_cmd": var(rec["v_cmd"], D, "m/s", "speed command (held over [t, t+dt))"),
            "omega_cmd": var(rec["omega_cmd"], D, "rad/s", "turn-rate command"),
            "variance_px": var(rec["variance_px"], D, "m^2", "variance of the px estimate"),
            "variance_py": var(rec["variance_py"], D, "m^2", "variance of the py estimate"),
            "covariance_pxpy": var(rec["covariance_pxpy"], D, "m^2", "px-py covariance"),
            "sigma_px": var(np.sqrt(rec["variance_px"]), D, "m", "standard deviation of px"),
            "sigma_py": var(np.sqrt(rec["variance_py"]), D, "m", "standard deviation of py"),
            "variance_along": var(along_var, D, "m^2", "variance along the track"),
            "variance_cross": var(cross_var, D, "m^2", "variance across the track"),
            "sigma_along": var(np.sqrt(np.maximum(along_var, 0)), D, "m",
                               "standard deviation along the track"),
            "sigma_cross": var(np.sqrt(np.maximum(cross_var, 0)), D, "m",
                               "standard deviation across the track"),
            "nees_xy": var(rec["nees_xy"], D, "1", "x-y NEES (2 degrees of freedom)"),
            "separation": var(rec["separation"], D, "m", "distance to the predecessor (3-D)"),
            "min_separation": var(rec["min_separation"], ("time", "platoon"), "m",
                                  "smallest distance between two agents of the platoon"),
            "cross_track": var(cross, D, "m", "signed cross-track error of the truth (left +)"),
            "path_s": var(s, D, "m", "arclength of the nearest path point"),
            "r_d": var(rec["r_d"], ("time", "platoon"), "m", "desired separation (Eq. 12)"),
            "p_max": var(P, ("time", "platoon"), "m^2",
                         "largest px or py variance of the platoon (P of Eq. 12)"),
            "x_target": var(rec["x_target"], ("time", "platoon", "state"), "m, m, m, rad",
                            "virtual target (agent 0)"),
            "nis": var(rec["nis"], ("update_time", "estimator"), "1", "normalized innovation squared"),
            "nis_dof": var(rec["nis_dof"], ("update_time", "estimator"), "1",
                           "scalar measurement rows of the update"),
            "gps_fix": var(rec["gps"].astype(np.int8), ("update_time",), "1",
                           "1 when the leaders had a GPS fix"),
            **_estimator_variables(rec, var),
            "active": var(active.astype(np.int8), ("platoon", "agent"), "1", "slot in use"),
        },
        coords={
            "time": ("time", np.asarray(time_s, float), {"units": "s"}),
            "platoon": pid,
            "agent": np.arange(n),
            "state": ["px", "py", "pz", "psi"],
            "update_time": ("update_time", np.asarray(update_time_s, float), {"units": "s"}),
            "estimator": pid if rec["nis"].shape[1] == B else np.arange(rec["nis"].shape[1]),
            "platoon_name": ("platoon", [p.name or f"platoon {pid[b]}" for b, p in enumerate(config.platoons)]),
        },
        attrs=dict(attrs),
    )


class SummaryAccumulator:
    """The summary of a run, accumulated chunk by chunk (streamed runs) or at once.

    Per active agent: sums of squared x and y estimation errors, of NEES and of squared
    cross-track errors with their counts, and the largest px and py variances; per run: the
    smallest intra-platoon separation, the NIS and row sums, the gated counts.

    Parameters
    ----------
    active : numpy.ndarray of bool, shape (B, n)
    """

    #: Above this many agents the summary lists the worst agents only.
    MAX_LISTED_AGENTS = 1000
    #: How many worst agents a large fleet's summary lists.
    WORST = 20

    def __init__(self, active):
        self.active = np.asarray(active, bool)
        self.bb, self.ii = np.nonzero(self.active)
        k = self.bb.size
        self.sq = np.zeros((3, k))  # squared x error, y error, cross-track
        self.cnt = np.zeros((3, k), np.int64)
        self.nees = np.zeros(k)
        self.nees_cnt = np.zeros(k, np.int64)
        self.max_var = np.full((2, k), np.nan)
        self.min_sep = np.inf
        self.nis = 0.0
        self.nis_cnt = 0
        self.dof = 0.0
        self.dof_cnt = 0
        self.gated: dict = {}

    def add(self, ds) -> None:
        """Fold in the records of a dataset or chunk.

        Parameters
        ----------
        ds : xarray.Dataset
            Variables of :func:`build_dataset` (any ``time`` and ``update_time`` slice).
        """
        bb, ii = self.bb, self.ii
        xt, xe = ds.x_true.values, ds.x_est.values
        for r, e in enumerate((xe[:, bb, ii, 0] - xt[:, bb, ii, 0], xe[:, bb, ii, 1] - xt[:, bb, ii, 1],
                               ds.cross_track.values[:, bb, ii])):
            ok = np.isfinite(e)
            self.sq[r] += np.where(ok, e * e, 0.0).sum(axis=0)
            self.cnt[r] += ok.sum(axis=0)
        ne = ds.nees_xy.values[:, bb, ii]
        ok = np.isfinite(ne)
        self.nees += np.where(ok, ne, 0.0).sum(axis=0)
        self.nees_cnt += ok.sum(axis=0)
        for r, name in enumerate(("variance_px", "variance_py")):
            self.max_var[r] = np.fmax(self.max_var[r], _nanreduce(np.nanmax, ds[name].values[:, bb, ii]))
        ms = ds.min_separation.values
        if np.isfinite(ms).any():
            self.min_sep = min(self.min_sep, float(np.nanmin(ms)))
        nis = ds.nis.values
        self.nis += float(np.nansum(nis))
        self.nis_cnt += int(np.isfinite(nis).sum())
        self.dof += float(ds.nis_dof.values.sum())
        self.dof_cnt += int(ds.nis_dof.size)
        for k in ds.data_vars:
            if k.startswith("gated_"):
                kind = k[len("gated_"):]
                self.gated[kind] = self.gated.get(kind, 0) + int(ds[k].values.sum())

    def agent_rows(self) -> list:
        """One dict per active agent (:data:`AGENT_KEYS` and more), in slot order.

        Returns
        -------
        list of dict
        """
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.where(self.cnt > 0, np.sqrt(self.sq / np.maximum(self.cnt, 1)), np.nan)
            nees = np.where(self.nees_cnt > 0, self.nees / np.maximum(self.nees_cnt, 1), np.nan)
        sig = np.sqrt(self.max_var)
        return [{
            "platoon": int(b), "index": int(i),
            "rmse_x_m": float(rms[0, k]), "rmse_y_m": float(rms[1, k]),
            "max_sigma_x_m": float(sig[0, k]), "max_sigma_y_m": float(sig[1, k]),
            "max_variance_x_m2": float(sig[0, k] ** 2), "max_variance_y_m2": float(sig[1, k] ** 2),
            "nees_xy_mean": float(nees[k]), "path_rms_m": float(rms[2, k]),
        } for k, (b, i) in enumerate(zip(self.bb, self.ii))]

    def summary(self, attrs, *, collisions, wall_time_s, monitors=None) -> dict:
        """The summary dict (see :meth:`SimulationResult.summary`).

        Parameters
        ----------
        attrs : dict
            Dataset attributes (:func:`run_attrs`).
        collisions : list
            Collision events.
        wall_time_s : float
            Wall time of the run (s).
        monitors : list, optional
            Monitor reports, stored under ``monitors`` when given.

        Returns
        -------
        dict
        """
        rows = self.agent_rows()
        duration = float(attrs["duration_s"])
        wall = float(wall_time_s)
        out = {
            "scenario": attrs["scenario"],
            "seed": int(attrs["seed"]),
            "n_agents": int(self.bb.size),
            "duration_s": duration,
            "wall_time_s": wall,
            "real_time_factor": duration / wall if wall > 0 else None,
            "collisions": len(collisions),
            "collision_events": collisions,
            "min_separation_m": self.min_sep if np.isfinite(self.min_sep) else None,
            "nis_mean": self.nis / self.nis_cnt if self.nis_cnt else None,
            "nis_dof_mean": self.dof / self.dof_cnt if self.dof_cnt else None,
            "feedback": attrs["feedback"],
            "estimator_kind": attrs.get("estimator_kind", "ekf"),
            "estimator_prediction": attrs.get("estimator_prediction", "euler"),
            "gated_rows": dict(self.gated),
            "functions_key": attrs["functions_key"],
        }
        if len(rows) <= self.MAX_LISTED_AGENTS:
            out["agents"] = rows
        else:
            out.update(_fleet_aggregates(rows, self.WORST))
        if monitors is not None:
            out["monitors"] = monitors
        return out


def _finite_or_none(func, v):
    ok = v[np.isfinite(v)]
    return float(func(ok)) if ok.size else None


def _fleet_aggregates(rows, worst):
    """Per-platoon rows, percentiles over agents and the worst agents of a large fleet."""
    keys = ("rmse_x_m", "rmse_y_m", "max_sigma_x_m", "max_sigma_y_m", "nees_xy_mean", "path_rms_m")
    table = {k: np.array([r[k] for r in rows], float) for k in keys}
    platoon = np.array([r["platoon"] for r in rows])
    percentiles = {}
    for k, v in table.items():
        ok = v[np.isfinite(v)]
        percentiles[k] = ({f"p{q}": float(np.percentile(ok, q)) for q in (50, 90, 99)}
                          | {"max": float(ok.max())}) if ok.size else None
    starts = np.flatnonzero(np.r_[True, np.diff(platoon) != 0])  # rows are in slot order
    platoons = []
    for a, b in zip(starts, np.r_[starts[1:], platoon.size]):
        platoons.append({
            "platoon": int(platoon[a]), "agents": int(b - a),
            "rmse_x_m_max": _finite_or_none(np.max, table["rmse_x_m"][a:b]),
            "rmse_y_m_max": _finite_or_none(np.max, table["rmse_y_m"][a:b]),
            "max_sigma_x_m": _finite_or_none(np.max, table["max_sigma_x_m"][a:b]),
            "max_sigma_y_m": _finite_or_none(np.max, table["max_sigma_y_m"][a:b]),
            "nees_xy_mean": _finite_or_none(np.mean, table["nees_xy_mean"][a:b]),
        })
    score = np.fmax(table["rmse_x_m"], table["rmse_y_m"])
    score = np.where(np.isfinite(score), score, -np.inf)
    top = np.argsort(-score, kind="stable")[:worst]
    return {
        "agents": [rows[k] for k in top],
        "agents_listed": f"the {len(top)} worst of {len(rows)} agents by max(rmse_x_m, rmse_y_m)",
        "percentiles": percentiles,
        "platoons": platoons,
    }


class StreamedResult:
    """A run whose records were streamed to chunk files (``simulate(..., stream_to=FOLDER)``).

    Parameters
    ----------
    folder : str or pathlib.Path
        The run's chunk folder.
    summary : dict
        The accumulated summary.

    Attributes
    ----------
    folder : pathlib.Path
    """

    def __init__(self, folder, summary):
        self.folder = Path(folder)
        self._summary = summary

    def summary(self) -> dict:
        """The accumulated ``summary.json`` content (see :meth:`SimulationResult.summary`).

        Returns
        -------
        dict
        """
        return self._summary

    def open(self):
        """The chunks as one dataset (:func:`open_chunks`).

        Returns
        -------
        xarray.Dataset
        """
        return open_chunks(self.folder)


def chunk_files(folder) -> list:
    """The finished chunk files of a streamed run, in time order.

    Parameters
    ----------
    folder : str or pathlib.Path

    Returns
    -------
    list of pathlib.Path
    """
    return sorted(Path(folder).glob("chunk-*.nc"))


def open_chunks(folder):
    """The finished chunks of a streamed run (complete or killed) as one dataset.

    Every chunk file is written whole and renamed into place, so a run killed at any moment
    leaves only complete chunks: this reads all of them. Variables along ``time`` are
    concatenated along ``time``, those along ``update_time`` along ``update_time``.

    Parameters
    ----------
    folder : str or pathlib.Path
        A chunk folder (``result.chunks``).

    Returns
    -------
    xarray.Dataset
        Loaded into memory.

    Raises
    ------
    ValueError
        No chunk in ``folder`` (nor in every ``shard-*`` folder of a sharded run's, whose shards
        are joined into one dataset by platoon), or a chunk file that does not read (one line
        naming it).
    """
    import xarray as xr

    if not Path(folder).is_dir():
        raise ValueError(f"{str(folder)!r} is not a folder (give a run's result.chunks folder)")
    files = chunk_files(folder)
    if not files:
        shards = sorted(p for p in Path(folder).glob("shard-*") if p.is_dir())
        if shards and all(chunk_files(p) for p in shards):
            return _join_shards([open_chunks(p) for p in shards])
        hint = (f"; a sharded run's folder, with no chunk in "
                f"{', '.join(p.name for p in shards if not chunk_files(p))}" if shards else "")
        raise ValueError(f"{str(folder)!r} holds no finished chunk (chunk-*.nc){hint}")
    parts = []
    for f in files:
        try:
            parts.append(xr.load_dataset(f, engine="netcdf4"))
        except (OSError, ValueError) as exc:  # written whole and renamed: damaged afterwards
            raise ValueError(f"{f.name} in {str(folder)!r} is damaged or not a chunk file "
                             f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                             "move it aside to read the others") from None
    first = parts[0]
    upd = [k for k in first.data_vars if "update_time" in first[k].dims]
    timed = [k for k in first.data_vars if "time" in first[k].dims]
    static = [k for k in first.data_vars if k not in upd and k not in timed]
    kw = dict(data_vars="minimal", coords="minimal", compat="override", join="override",
              combine_attrs="override")
    a = xr.concat([p[timed] for p in parts], dim="time", **kw)
    b = xr.concat([p[upd] for p in parts], dim="update_time", **kw)
    ds = xr.merge([a, b, parts[-1][static]], combine_attrs="override", compat="override", join="outer")
    ds.attrs = dict(parts[-1].attrs)
    return ds


def collision_order(c):
    """Sort key of collision records: time (s), platoon, agents (one order for every writer)."""
    return (c["t_s"], c["platoon"], c["agents"])


def _join_shards(parts):
    """One dataset of a sharded run's shards (each :func:`open_chunks` of its folder).

    The shards' ``platoon`` (and per-platoon ``estimator``) coordinates are the platoons'
    indices in the whole fleet: the variables along them are concatenated and sorted by them,
    the others (times, GPS fixes) taken from the first shard. Shards with fewer agent slots are
    padded (``active`` 0, NaN elsewhere), and their times cut to the shortest (a killed run's
    shards may hold different numbers of chunks).
    """
    import xarray as xr

    n = max(p.sizes["agent"] for p in parts)
    T = min(p.sizes["time"] for p in parts)
    U = min(p.sizes["update_time"] for p in parts)
    parts = [p.isel(time=slice(0, T), update_time=slice(0, U)) for p in parts]
    parts = [p if p.sizes["agent"] == n else p.reindex(agent=np.arange(n), fill_value={"active": 0})
             for p in parts]
    first = parts[0]
    along_p = [k for k in first.data_vars if "platoon" in first[k].dims]
    along_e = [k for k in first.data_vars if "estimator" in first[k].dims and k not in along_p]
    rest = [k for k in first.data_vars if k not in along_p and k not in along_e]
    kw = dict(data_vars="minimal", coords="minimal", compat="override", join="override",
              combine_attrs="override")
    a = xr.concat([p[along_p] for p in parts], dim="platoon", **kw).sortby("platoon")
    b = xr.concat([p[along_e] for p in parts], dim="estimator", **kw).sortby("estimator")
    ds = xr.merge([a, b, first[rest]], combine_attrs="override", compat="override", join="outer")
    ds.attrs = dict(parts[-1].attrs)
    ds.attrs["n_agents"] = int(sum(int(p.attrs.get("n_agents", 0)) for p in parts))
    ds.attrs["shards"] = len(parts)
    collisions = [c for p in parts for c in json.loads(p.attrs.get("collisions", "[]"))]
    ds.attrs["collisions"] = json.dumps(sorted(collisions, key=collision_order))
    return ds


def _estimator_variables(rec, var):
    """Per update time and estimator: log-likelihood, and NIS, rows and gated count per kind."""
    from platoon.ekf import MEASUREMENT_KINDS

    D = ("update_time", "estimator")
    out = {}
    if "loglik" in rec:
        out["loglik"] = var(rec["loglik"], D, "1", "Gaussian log-likelihood of the update's innovations")
    for kind in MEASUREMENT_KINDS:
        if f"nis_{kind}" not in rec:
            continue
        out[f"nis_{kind}"] = var(rec[f"nis_{kind}"], D, "1",
                                 f"sum of the marginal NIS of the {kind} measurements used")
        out[f"dof_{kind}"] = var(rec[f"dof_{kind}"], D, "1", f"scalar {kind} rows used")
        out[f"gated_{kind}"] = var(rec[f"gated_{kind}"], D, "1",
                                   f"{kind} measurements rejected by the chi-square gate")
    return out


def _nanreduce(func, a):
    """``func`` (nanmax, nanmean) over time of ``a (T, k)``; NaN for all-NaN columns, no warning."""
    ok = np.isfinite(a).any(axis=0)
    out = np.full(a.shape[1:], np.nan)
    if ok.any():
        out[ok] = func(a[:, ok], axis=0)
    return out


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def load_result(path: str | os.PathLike) -> SimulationResult:
    """Read a result written by :meth:`SimulationResult.to_netcdf`.

    Parameters
    ----------
    path : str or pathlib.Path

    Returns
    -------
    SimulationResult
    """
    import xarray as xr

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"result file {str(path)!r} does not exist")
    return SimulationResult(xr.load_dataset(path, engine="netcdf4"))
