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

__all__ = ["SimulationResult", "load_result", "SUMMARY_KEYS", "AGENT_KEYS"]

#: Keys every ``summary()`` (and ``summary.json``) holds.
SUMMARY_KEYS = ("scenario", "seed", "duration_s", "wall_time_s", "collisions", "min_separation_m",
                "agents")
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
        import xarray as xr

        from platoon import metrics

        T1, B, n, _ = rec["x_true"].shape
        dt = config.dt_s
        time_s = np.arange(T1) * dt
        upd_every = int(round(config.estimator.update_interval_s / dt))
        n_upd = rec["nis"].shape[0]
        s, cross, heading = metrics.path_errors(paths, rec["x_true"][..., :2], active)
        along_var, cross_var = metrics.path_frame_variance(
            rec["variance_px"], rec["variance_py"], rec["covariance_pxpy"], heading)
        P = metrics.p_max(rec["variance_px"], rec["variance_py"], active)
        D = ("time", "platoon", "agent")

        def var(data, dims, units, long_name):
            return (dims, data, {"units": units, "long_name": long_name})

        ds = xr.Dataset(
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
                "time": ("time", time_s, {"units": "s"}),
                "platoon": np.arange(B),
                "agent": np.arange(n),
                "state": ["px", "py", "pz", "psi"],
                "update_time": ("update_time", (np.arange(n_upd) + 1) * upd_every * dt, {"units": "s"}),
                "estimator": np.arange(rec["nis"].shape[1]),
                "platoon_name": ("platoon", [p.name or f"platoon {b}" for b, p in enumerate(config.platoons)]),
            },
            attrs={
                "scenario": config.name,
                "scenario_json": config.to_json(),
                "scenario_toml": config.to_toml(),
                "seed": int(seed),
                "versions": json.dumps(_versions()),
                "functions_key": functions_key,
                "wall_time_s": float(wall_time_s),
                "duration_s": float(config.duration_s),
                "dt_s": float(config.dt_s),
                "collision_distance_m": float(config.collision_distance_m),
                "collisions": json.dumps(collisions),
                "monitors": json.dumps(monitors, default=_json_default),
                "feedback": config.estimator.feedback,
                "estimator_kind": config.estimator.kind,
                "estimator_prediction": config.estimator.prediction,
                "gate_probability": str(config.estimator.gate_probability),
            },
        )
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
            ``scenario``, ``seed``, ``duration_s``, ``wall_time_s``, ``real_time_factor``,
            ``collisions`` (int, agent pairs), ``collision_events`` (list), ``min_separation_m``,
            ``nis_mean``, ``nis_dof_mean``, ``functions_key``, ``feedback``, ``estimator_kind``,
            ``estimator_prediction``, ``gated_rows`` (measurements rejected by the chi-square
            gate over the run, per kind) and ``agents``: one
            entry per active agent with ``platoon``, ``index``, ``rmse_x_m``, ``rmse_y_m``,
            ``max_sigma_x_m``, ``max_sigma_y_m``, ``nees_xy_mean``, ``path_rms_m`` (RMS
            cross-track error of the truth), ``max_variance_x_m2``, ``max_variance_y_m2``.
        """
        from platoon.metrics import rmse

        ds = self.dataset
        active = ds.active.values.astype(bool)
        bb, ii = np.nonzero(active)
        err = (ds.x_est.values - ds.x_true.values)[:, bb, ii]  # (T, k, 4), active slots only
        rx = rmse(err[..., 0])
        ry = rmse(err[..., 1])
        sx = _nanreduce(np.nanmax, ds.sigma_px.values[:, bb, ii])
        sy = _nanreduce(np.nanmax, ds.sigma_py.values[:, bb, ii])
        nees = _nanreduce(np.nanmean, ds.nees_xy.values[:, bb, ii])
        path_rms = rmse(ds.cross_track.values[:, bb, ii])
        agents = []
        for k, (b, i) in enumerate(zip(bb, ii)):
            agents.append({
                "platoon": int(b), "index": int(i),
                "rmse_x_m": float(rx[k]), "rmse_y_m": float(ry[k]),
                "max_sigma_x_m": float(sx[k]), "max_sigma_y_m": float(sy[k]),
                "max_variance_x_m2": float(sx[k] ** 2), "max_variance_y_m2": float(sy[k] ** 2),
                "nees_xy_mean": float(nees[k]), "path_rms_m": float(path_rms[k]),
            })
        ms = ds.min_separation.values
        min_sep = float(np.nanmin(ms)) if np.isfinite(ms).any() else None
        nis = ds.nis.values
        wall = float(ds.attrs["wall_time_s"])
        return {
            "scenario": ds.attrs["scenario"],
            "seed": int(ds.attrs["seed"]),
            "duration_s": float(ds.attrs["duration_s"]),
            "wall_time_s": wall,
            "real_time_factor": float(ds.attrs["duration_s"]) / wall if wall > 0 else None,
            "collisions": len(self.collisions),
            "collision_events": self.collisions,
            "min_separation_m": min_sep,
            "nis_mean": float(np.nanmean(nis)) if np.isfinite(nis).any() else None,
            "nis_dof_mean": float(np.mean(ds.nis_dof.values)) if ds.nis_dof.size else None,
            "feedback": ds.attrs["feedback"],
            "estimator_kind": ds.attrs.get("estimator_kind", "ekf"),
            "estimator_prediction": ds.attrs.get("estimator_prediction", "euler"),
            "gated_rows": {k[len("gated_"):]: int(ds[k].values.sum()) for k in ds.data_vars
                           if k.startswith("gated_")},
            "functions_key": ds.attrs["functions_key"],
            "agents": agents,
        }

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
