"""The simulation loop: truth, sensors, centralized EKF and guidance, for B platoons at once.

Time stepping (documented choice)
---------------------------------
* The truth and the controller run at ``dt_s`` (default 0.1 s). The truth is integrated with
  the midpoint rule (``truth_integrator = "midpoint"``, default) or the Euler rule of the
  EKF's own model (``"euler"``) over the generated ``motion`` function (Eq. 4). The EKF's Euler
  prediction lags the midpoint truth in turns (a bias not in Q): on the figure-8 this makes the
  tail agents' x-y NEES grow along the platoon; with ``"euler"`` it is consistent. Its inputs
  are the commands
  plus the white noises ``zeta_v``, ``zeta_omega`` of spectral densities ``q_v``, ``q_omega``,
  held over the step (variance ``q / dt``).
* The EKF predicts every step (the controller flies on the estimate at its own rate, SPEC 3)
  with ``ceil(N dt / update_interval)`` Euler substeps, i.e. ``N`` substeps between two updates
  when ``dt`` divides the update interval; it updates every ``update_interval_s`` (default
  1 s) with the altimeters, the radar pairs within range and the leaders' GPS when due.
* Algorithm 1 runs every step on the estimates (``estimator.feedback = "estimate"``) or on the
  truth (``"truth"``), batched over platoons (:mod:`platoon.guidance`).

One ``numpy.random.Generator`` seeded from ``seed`` draws, in a fixed order, the initial
estimation errors, the process noise of every step and the measurement noise, so one seed gives
bit-identical results.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from platoon.config import ScenarioConfig
from platoon.guidance import Guidance, dynamic_separation

__all__ = ["simulate", "initial_states"]

#: Radar pairs closer than this (m) are not measured (range and bearing are undefined).
RADAR_MIN_RANGE_M = 1e-3


def _path_groups(config):
    """Distinct path objects and, for each, the platoons flying it (one path call per group)."""
    groups = {}
    for b, p in enumerate(config.platoons):
        groups.setdefault(p.path, []).append(b)
    return [(spec.build(), np.array(bs)) for spec, bs in groups.items()]


def _initial_r_d(config):
    g = config.guidance
    if g.separation == "fixed":
        return np.full(config.n_platoons, g.r_d_m)
    P0 = config.estimator.initial_sigma_m**2
    return np.full(config.n_platoons, float(dynamic_separation(P0, g.r_d_min_m, g.r_d_max_m,
                                                                 g.p_min_m2, g.p_max_m2)))


def initial_states(config: ScenarioConfig, paths=None):
    """Initial true states, activity mask and leader arclength of every platoon.

    Agents start on the path behind their leader, ``spacing_m`` (default the initial ``r_d``)
    apart along the path, offset by ``initial_cross_track_m`` to the left and
    ``initial_heading_deg`` from the path direction (a scalar applies to the followers, a list
    to each agent).

    Parameters
    ----------
    config : ScenarioConfig
    paths : list of platoon.paths.Path, optional
        One per platoon (default built from the config).

    Returns
    -------
    x : numpy.ndarray, shape (B, n, 4)
        ``[px, py, pz, psi]`` (m, m, m, rad); inactive slots hold zeros.
    active : numpy.ndarray of bool, shape (B, n)
    s_leader : numpy.ndarray, shape (B,)
        Arclength of each leader on its path (m).
    """
    B, n = config.n_platoons, config.max_agents
    if paths is None:
        paths = [p.path.build() for p in config.platoons]
    r_d0 = _initial_r_d(config)
    x = np.zeros((B, n, 4))
    active = np.zeros((B, n), bool)
    s_leader = np.zeros(B)
    for b, spec in enumerate(config.platoons):
        m = spec.agents
        active[b, :m] = True
        spacing = spec.spacing_m if spec.spacing_m is not None else r_d0[b]
        path = paths[b]
        if spec.start_s_m is not None:
            s0 = spec.start_s_m
        else:
            s0 = 0.0 if path.closed else (m - 1) * spacing
        s_leader[b] = s0
        s = s0 - spacing * np.arange(m)
        pts = path.point(s)
        hd = path.heading(s)
        offsets = []
        for value in (spec.initial_cross_track_m, spec.initial_heading_deg):
            arr = np.asarray(value, float)
            if arr.ndim == 0:
                arr = np.concatenate([[0.0], np.full(m - 1, float(arr))])
            offsets.append(arr)
        cross, dpsi = offsets
        normal = np.stack([-np.sin(hd), np.cos(hd)], axis=1)
        x[b, :m, :2] = pts + cross[:, None] * normal
        x[b, :m, 2] = spec.altitude_m
        x[b, :m, 3] = np.angle(np.exp(1j * (hd + np.radians(dpsi))))
    return x, active, s_leader


class _Events:
    """Speed overrides of the scheduled events, applied when their time comes."""

    def __init__(self, events, B, n):
        self.events = sorted(events, key=lambda e: e.t_s)
        self.k = 0
        self.override = np.full((B, n), np.nan)

    def apply(self, t, eps):
        while self.k < len(self.events) and self.events[self.k].t_s <= t + eps:
            e = self.events[self.k]
            self.override[e.platoon, e.agent] = {"stop": 0.0, "speed": e.value_mps, "resume": np.nan}[e.action]
            self.k += 1
        return self.override


def _check_monitors(monitors):
    monitors = tuple(monitors)
    for m in monitors:
        if not (callable(getattr(m, "step", None)) and callable(getattr(m, "report", None))):
            raise TypeError(
                f"monitors must have step(t, x_true, active) and report() methods, got {type(m).__name__}"
            )
    return monitors


def simulate(config: ScenarioConfig, *, seed=None, progress=False, monitors=(), functions=None):
    """Run a scenario.

    Parameters
    ----------
    config : ScenarioConfig
        The scenario (:func:`platoon.config.load_scenario`).
    seed : int, optional
        Seed of the run (>= 0); default ``config.seed``.
    progress : bool
        Show a tqdm progress bar on stderr.
    monitors : sequence
        Objects with ``step(t (s), x_true (B, n, 4), active (B, n))``, called after every
        step, and ``report() -> dict``, stored in the result.
    functions : GeneratedFunctions, optional
        Default :func:`platoon.loader.load_functions`.

    Returns
    -------
    platoon.results.SimulationResult
    """
    if not isinstance(config, ScenarioConfig):
        raise TypeError(f"config must be a ScenarioConfig, got {type(config).__name__}")
    if seed is None:
        seed = config.seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    monitors = _check_monitors(monitors)
    from platoon.ekf import CentralizedEKF
    from platoon.loader import load_functions
    from platoon.results import SimulationResult
    from platoon.sensors import find_radar_pairs, gps_due, simulate_measurements

    wall0 = time.perf_counter()
    fns = load_functions() if functions is None else functions
    g, sc, ec = config.guidance, config.sensors, config.estimator
    B, n, T, dt = config.n_platoons, config.max_agents, config.n_steps, config.dt_s
    rng = np.random.default_rng(int(seed))
    groups = _path_groups(config)
    paths = [None] * B
    for path, bs in groups:
        for b in bs:
            paths[b] = path
    guidance = Guidance.from_config(fns, g, config.limits)
    noise = sc.noise()

    # ---- initial state -----------------------------------------------------------------------
    x, active, s_leader = initial_states(config, paths)
    v_d = np.array([p.v_d_mps for p in config.platoons])
    leader_target = np.array([p.leader == "target" for p in config.platoons])
    omega_const = np.array([0.0 if p.omega_d_dps == "path" else math.radians(p.omega_d_dps)
                            for p in config.platoons])
    omega_from_path = np.array([p.omega_d_dps == "path" for p in config.platoons])
    r_d = _initial_r_d(config)
    s_target = s_leader + r_d
    s_flown = s_leader.copy()

    def target_states(s):
        xt = np.zeros((B, 4))
        for path, bs in groups:
            xt[bs, :2] = path.point(s[bs])
            xt[bs, 3] = path.heading(s[bs])
        xt[:, 2] = x[:, 0, 2]
        return xt

    fleet = ec.scope == "fleet"
    Be, ne = (1, B * n) if fleet else (B, n)
    active_e = active.reshape(Be, ne)
    slot_platoon = np.repeat(np.arange(B), n).reshape(Be, ne) if fleet else None
    topology = "all" if fleet else sc.topology
    sig = ec.initial_sigma_m
    sig_h = math.radians(ec.initial_sigma_heading_deg)
    std0 = np.array([sig, sig, sig, sig_h])
    x_hat0 = x + rng.standard_normal(x.shape) * std0 * active[..., None]
    P0 = np.broadcast_to(np.diag(std0**2), (Be, ne, 4, 4)).copy()
    ekf = CentralizedEKF(x_hat0.reshape(Be, ne, 4), P0, q_v=ec.q_v_m2ps, q_omega=ec.q_omega_rad2ps,
                         noise=noise, active=active_e, functions=fns)
    upd_every = int(round(ec.update_interval_s / dt))
    substeps = max(1, math.ceil(ec.substeps * dt / ec.update_interval_s - 1e-9))
    n_upd = T // upd_every
    q_std = np.sqrt(np.array([ec.q_v_m2ps, ec.q_omega_rad2ps]) / dt) if ec.process_noise else np.zeros(2)
    events = _Events(config.events, B, n)
    leader_mask = np.zeros((B, n), bool)
    leader_mask[:, 0] = True
    leader_mask &= active
    diag = 4 * np.arange(ne)
    midpoint = config.truth_integrator == "midpoint"

    # ---- preallocated records (time first) ---------------------------------------------------
    rec = {
        "x_true": np.full((T + 1, B, n, 4), np.nan),
        "x_est": np.full((T + 1, B, n, 4), np.nan),
        "v_cmd": np.full((T + 1, B, n), np.nan),
        "omega_cmd": np.full((T + 1, B, n), np.nan),
        "variance_px": np.full((T + 1, B, n), np.nan),
        "variance_py": np.full((T + 1, B, n), np.nan),
        "covariance_pxpy": np.full((T + 1, B, n), np.nan),
        "nees_xy": np.full((T + 1, B, n), np.nan),
        "separation": np.full((T + 1, B, n), np.nan),
        "min_separation": np.full((T + 1, B), np.nan),
        "r_d": np.full((T + 1, B), np.nan),
        "x_target": np.full((T + 1, B, 4), np.nan),
        "nis": np.full((n_upd, Be), np.nan),
        "nis_dof": np.zeros((n_upd, Be), np.int64),
        "gps": np.zeros((n_upd,), bool),
    }
    collided = np.zeros((B, n, n), bool)
    first_collision = np.full((B, n, n), np.nan)
    iu = np.triu_indices(n, 1)
    pair_active = active[:, iu[0]] & active[:, iu[1]]
    cd = config.collision_distance_m

    def record(k, x_t, x_target, r_d_now):
        xe = ekf.x.reshape(B, n, 4)
        P = ekf.P
        rec["x_true"][k] = x_t
        rec["x_est"][k] = np.where(active[..., None], xe, np.nan)
        var = np.stack([P[:, diag, diag], P[:, diag + 1, diag + 1], P[:, diag, diag + 1]], axis=-1)
        var = var.reshape(B, n, 3)
        rec["variance_px"][k] = np.where(active, var[..., 0], np.nan)
        rec["variance_py"][k] = np.where(active, var[..., 1], np.nan)
        rec["covariance_pxpy"][k] = np.where(active, var[..., 2], np.nan)
        rec["nees_xy"][k] = ekf.nees_xy(x_t.reshape(Be, ne, 4)).reshape(B, n)
        d_prev = np.linalg.norm(x_t[:, 1:, :3] - x_t[:, :-1, :3], axis=-1)
        rec["separation"][k, :, 1:] = np.where(active[:, 1:], d_prev, np.nan)
        if n > 1:
            diff = x_t[:, iu[0], :3] - x_t[:, iu[1], :3]
            dist = np.sqrt(np.einsum("bpi,bpi->bp", diff, diff))
            dist = np.where(pair_active, dist, np.inf)
            mins = dist.min(axis=1)
            rec["min_separation"][k] = np.where(np.isfinite(mins), mins, np.nan)
            hit = dist < cd
            if hit.any():
                bb, pp = np.nonzero(hit & ~collided[:, iu[0], iu[1]])
                collided[bb, iu[0][pp], iu[1][pp]] = True
                first_collision[bb, iu[0][pp], iu[1][pp]] = k * dt
        rec["r_d"][k] = r_d_now
        rec["x_target"][k] = np.where(leader_target[:, None], x_target, np.nan)

    x_target = target_states(s_target)
    record(0, x, x_target, r_d)
    v_now = np.where(active, v_d[:, None], 0.0)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=T, desc=config.name, unit="step", file=sys.stderr, leave=False)
    eps = 1e-9 * dt
    upd = 0
    for k in range(T):
        t = k * dt
        x_ctrl = x if ec.feedback == "truth" else ekf.x.reshape(B, n, 4)
        x_ctrl = np.where(active[..., None], x_ctrl, x)
        if g.separation == "dynamic":
            var = ekf.position_variance().reshape(B, n, 2)
            P_plat = np.where(active[..., None], var, 0.0).max(axis=(1, 2))
            r_d = dynamic_separation(P_plat, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)
            rec["r_d"][k] = r_d
        kappa = np.zeros(B)
        for path, bs in groups:
            kappa[bs] = path.curvature(s_flown[bs])
        omega_leader = np.where(omega_from_path, v_d * kappa, omega_const)
        cmd = guidance.commands(
            x_ctrl, active, r_d=r_d, v_d=v_d, leader_target=leader_target, x_target=x_target,
            omega_leader=omega_leader, override=events.apply(t, eps), v_now=v_now, dt=dt,
        )
        rec["v_cmd"][k] = np.where(active, cmd.v, np.nan)
        rec["omega_cmd"][k] = np.where(active, cmd.omega, np.nan)
        u = np.stack([cmd.v, cmd.omega], axis=-1)
        zeta = rng.standard_normal((B, n, 2)) * q_std
        u_true = np.where(active[..., None], u + zeta, 0.0)
        flat = x.reshape(B * n, 4)
        uf = u_true.reshape(B * n, 2)
        (k1,) = fns.motion(flat, uf)
        (k2,) = fns.motion(flat + 0.5 * dt * k1, uf) if midpoint else (k1,)
        x = (flat + dt * k2).reshape(B, n, 4)
        x[..., 3] = np.pi - np.mod(np.pi - x[..., 3], 2 * np.pi)
        v_now = cmd.v
        s_target = s_target + cmd.v_target * dt
        s_flown = s_flown + cmd.v[:, 0] * dt
        x_target = target_states(s_target)
        ekf.predict(u.reshape(Be, ne, 2), dt, substeps)
        if (k + 1) % upd_every == 0 and upd < n_upd:
            t1 = (k + 1) * dt
            due = gps_due(t1, sc.gps_interval_s, ec.update_interval_s)
            xe_true = x.reshape(Be, ne, 4)
            pb, pi, pj = find_radar_pairs(xe_true, active_e, sc.sensing_range_m, topology,
                                          platoon_of_slot=slot_platoon)
            if pb.size:
                keep = np.linalg.norm(xe_true[pb, pi, :3] - xe_true[pb, pj, :3], axis=-1) > RADAR_MIN_RANGE_M
                pb, pi, pj = pb[keep], pi[keep], pj[keep]
            meas = simulate_measurements(
                xe_true, active_e, noise, rng, gps_mask=(leader_mask & due).reshape(Be, ne),
                altimeter=True, radar_pairs=(pb, pi, pj), functions=fns,
            )
            info = ekf.update(meas)
            rec["nis"][upd] = np.where(info.dof > 0, info.nis, np.nan)
            rec["nis_dof"][upd] = info.dof
            rec["gps"][upd] = bool(due)
            upd += 1
        for m in monitors:
            m.step((k + 1) * dt, x, active)
        record(k + 1, x, x_target, r_d)
        if bar is not None and (k % 50 == 49 or k == T - 1):
            bar.update(k + 1 - bar.n)
    if bar is not None:
        bar.close()
    if g.separation == "dynamic":
        var = ekf.position_variance().reshape(B, n, 2)
        P_plat = np.where(active[..., None], var, 0.0).max(axis=(1, 2))
        rec["r_d"][T] = dynamic_separation(P_plat, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)
    wall = time.perf_counter() - wall0
    collisions = [
        {"platoon": int(b), "agents": [int(i), int(j)], "t_s": float(first_collision[b, i, j])}
        for b, i, j in zip(*np.nonzero(collided))
    ]
    return SimulationResult.from_records(
        config, rec, seed=int(seed), paths=paths, active=active, collisions=collisions,
        wall_time_s=wall, monitors=[{"monitor": type(m).__name__, "report": m.report()} for m in monitors],
        functions_key=str(getattr(fns, "key", "")),
    )
