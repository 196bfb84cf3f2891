"""The estimator on real data: the UTIAS MR.CLAM data set (SPEC section 8).

Five ground robots; their model is Eq. 4 without altitude, their robot-to-robot measurements
are the radar's range and azimuth (the generated ``radar2d``). :func:`run_mrclam` runs the
toolkit's :class:`platoon.ekf.CentralizedEKF` unchanged (``B = 1``, ``n = 5``): odometry
``[v, omega]`` as the inputs, robot-to-robot range and bearing as planar radar rows, one robot
given absolute ``[x, y, psi]`` fixes (ground truth plus seeded noise, the GPS rows of Eq. 5) at
a fixed interval, landmarks off by default. ``pz`` is not observed and has no process noise
(``pz' = 0``); its variance stays at its initial value and does not couple to anything.

Noise parameters (:func:`estimate_noise`) are estimated from the data against the ground truth:
odometry spectral densities from the distance and heading errors accumulated over 1 s windows
(``q = var(error) / 1 s``), range and bearing standard deviations from robust (median absolute
deviation) residuals of the robot-to-robot measurements. The fix noise is chosen
(0.05 m, 2 deg), since the fixes are synthetic.
"""
from __future__ import annotations

import io
import lzma
import os
import re
import tarfile
import zlib
from dataclasses import dataclass, field

import numpy as np

from platoon.sensors import Measurements, SensorNoise, wrap_angle

__all__ = ["MRCLAMData", "MRCLAMResult", "load_mrclam", "estimate_noise", "run_mrclam"]

N_ROBOTS = 5


@dataclass
class MRCLAMData:
    """One MR.CLAM data set in memory (times in s since the data set's epoch, SI units).

    Attributes
    ----------
    odometry : list of numpy.ndarray, each (k, 3)
        Per robot: time (s), forward velocity (m/s), angular velocity (rad/s).
    measurements : list of numpy.ndarray, each (k, 4)
        Per robot: time (s), subject number (robots 1-5, landmarks 6-20), range (m), bearing (rad).
    groundtruth : list of numpy.ndarray, each (k, 4)
        Per robot: time (s), x (m), y (m), orientation (rad).
    landmarks : dict of int to numpy.ndarray (2,)
        Landmark subject number -> position ``[x, y]`` (m).
    name : str
    """

    odometry: list
    measurements: list
    groundtruth: list
    landmarks: dict
    name: str = ""


#: Columns each file must have (leading ones read, the rest ignored), named for messages.
_COLUMNS = {
    "Odometry": ("time (s)", "forward velocity (m/s)", "angular velocity (rad/s)"),
    "Measurement": ("time (s)", "barcode", "range (m)", "bearing (rad)"),
    "Groundtruth": ("time (s)", "x (m)", "y (m)", "orientation (rad)"),
    "Barcodes": ("subject", "barcode"),
    "Landmark_Groundtruth": ("subject", "x (m)", "y (m)"),
}


def _kind(filename: str) -> str:
    stem = filename[:-4]
    return stem.split("_", 1)[1] if stem.startswith("Robot") else stem


def _read_table(text: str, where: str) -> np.ndarray:
    """The numbers of one MR.CLAM ``.dat`` file, checked row by row on failure.

    Parameters
    ----------
    text : str
        The file's text (``#`` lines are comments).
    where : str
        The file's name for messages.

    Returns
    -------
    numpy.ndarray, shape (k, c)
        ``c`` the columns of the file's kind (:data:`_COLUMNS`), every value finite.

    Raises
    ------
    ValueError
        Naming the file and the line of the first row that is not ``c`` finite numbers, or
        saying that the file holds no data row; times of odometry and ground truth must not
        decrease, ranges must be >= 0.
    """
    names = _COLUMNS[_kind(os.path.basename(where))]
    c = len(names)
    lines = text.splitlines()
    data = [(k + 1, ln) for k, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not data:
        raise ValueError(f"MR.CLAM file {where} has no data rows (expected rows of {c} numbers: "
                         f"{', '.join(names)})")
    try:
        a = np.loadtxt(io.StringIO("\n".join(ln for _, ln in data)), ndmin=2, usecols=range(c))
    except ValueError:
        a = None
    if a is None or not np.isfinite(a).all():
        for lineno, ln in data:
            parts = ln.split()
            try:
                vals = [float(p) for p in parts[:c]]
            except ValueError:
                vals = None
            if len(parts) < c or vals is None or not np.isfinite(vals).all():
                raise ValueError(f"MR.CLAM file {where}, line {lineno}: expected {c} finite numbers "
                                 f"({', '.join(names)}), got {ln.strip()[:80]!r}")
        raise ValueError(f"MR.CLAM file {where} could not be read as rows of {c} numbers")  # pragma: no cover
    kind = _kind(os.path.basename(where))
    if kind in ("Odometry", "Groundtruth"):
        back = np.flatnonzero(np.diff(a[:, 0]) < 0)
        if back.size:
            lineno = data[back[0] + 1][0]
            raise ValueError(f"MR.CLAM file {where}, line {lineno}: time {a[back[0] + 1, 0]!r} s is "
                             f"earlier than the row before ({a[back[0], 0]!r} s); times must not decrease")
    if kind == "Measurement":
        neg = np.flatnonzero(a[:, 2] < 0)
        if neg.size:
            raise ValueError(f"MR.CLAM file {where}, line {data[neg[0]][0]}: range {a[neg[0], 2]!r} m "
                             f"is negative")
    return a


def _read_texts(path: str, wanted: list) -> dict:
    """The text of each wanted file of a folder or a tar archive (read in memory)."""
    texts = {}
    if os.path.isdir(path):
        for root, _, files in os.walk(path):
            for f in files:
                if f in wanted and f not in texts:
                    full = os.path.join(root, f)
                    try:
                        with open(full, encoding="utf-8", errors="replace") as fh:
                            texts[f] = fh.read()
                    except OSError as exc:
                        raise ValueError(f"MR.CLAM file {full} cannot be read: {exc.strerror or exc}") from None
        return texts
    try:
        tar = tarfile.open(path, "r:*")
    except (tarfile.TarError, EOFError, lzma.LZMAError, zlib.error, OSError):
        raise ValueError(f"MR.CLAM path {path!r} is neither a folder nor a readable tar archive "
                         f"(.tar, .tar.xz, .tar.gz, .tar.bz2)") from None
    member = None
    try:
        with tar:
            for m in tar:
                member = m.name
                base = os.path.basename(m.name)
                if m.isfile() and base in wanted and base not in texts:
                    texts[base] = tar.extractfile(m).read().decode("utf-8", errors="replace")
    except (tarfile.TarError, EOFError, lzma.LZMAError, zlib.error, OSError) as exc:
        at = f" at member {member!r}" if member else ""
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"MR.CLAM archive {path!r} is truncated or corrupted{at} "
                         f"({type(exc).__name__}: {detail}); download it again") from None
    return texts


def load_mrclam(path: str | os.PathLike) -> MRCLAMData:
    """Read an MR.CLAM data set from its folder or its ``.tar.xz`` (read in memory).

    Parameters
    ----------
    path : str or os.PathLike
        A folder holding ``Robot{1..5}_{Odometry,Measurement,Groundtruth}.dat``,
        ``Barcodes.dat`` and ``Landmark_Groundtruth.dat`` (possibly in a sub-folder), or a
        ``.tar``/``.tar.xz`` archive of one.

    Returns
    -------
    MRCLAMData
        Subject barcodes of the measurements translated to subject numbers.

    Raises
    ------
    ValueError
        One line naming the file (and the line in it) for a missing path, a file that is not an
        archive, a truncated or corrupted archive, a missing file, an empty file, or a row that
        is not finite numbers.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"MR.CLAM path {path!r} does not exist (expected a folder or a .tar.xz)")
    wanted = [f"Robot{r}_{k}.dat" for r in range(1, N_ROBOTS + 1)
              for k in ("Odometry", "Measurement", "Groundtruth")]
    wanted += ["Barcodes.dat", "Landmark_Groundtruth.dat"]
    texts = _read_texts(path, wanted)
    missing = [w for w in wanted if w not in texts]
    if missing:
        raise ValueError(f"MR.CLAM data set {path!r} lacks {', '.join(missing)}")
    tables = {f: _read_table(texts[f], f) for f in wanted}
    to_subject = {int(bc): int(s) for s, bc in tables["Barcodes.dat"]}
    landmarks = {int(r[0]): np.array(r[1:3]) for r in tables["Landmark_Groundtruth.dat"]}
    odo, meas, gt = [], [], []
    for r in range(1, N_ROBOTS + 1):
        odo.append(tables[f"Robot{r}_Odometry.dat"])
        gt.append(tables[f"Robot{r}_Groundtruth.dat"])
        m = tables[f"Robot{r}_Measurement.dat"]
        subj = np.array([to_subject.get(int(b), -1) for b in m[:, 1]])
        m = m[subj > 0].copy()
        m[:, 1] = subj[subj > 0]
        meas.append(m)
    name = re.sub(r"(\.tar)?(\.xz|\.gz|\.bz2)?$", "", os.path.basename(path.rstrip("/")))
    return MRCLAMData(odo, meas, gt, landmarks, name)


def _gt_at(gt, t):
    """Ground truth ``[x, y, psi]`` (m, m, rad) linearly interpolated at times ``t`` (s)."""
    psi = np.unwrap(gt[:, 3])
    return np.column_stack([np.interp(t, gt[:, 0], gt[:, 1]), np.interp(t, gt[:, 0], gt[:, 2]),
                            wrap_angle(np.interp(t, gt[:, 0], psi))])


def estimate_noise(data: MRCLAMData, window_s=1.0):
    """Noise parameters of the data set, estimated against its ground truth.

    Parameters
    ----------
    data : MRCLAMData
    window_s : float
        Window (s) over which odometry errors are accumulated.

    Returns
    -------
    dict
        ``q_v`` (m^2/s), ``q_omega`` (rad^2/s), ``range_m`` (m), ``bearing_rad`` (rad).
    """
    ev, ew, er, eb = [], [], [], []
    for r in range(N_ROBOTS):
        odo, gt = data.odometry[r], data.groundtruth[r]
        t = np.arange(max(odo[0, 0], gt[0, 0]), min(odo[-1, 0], gt[-1, 0]), window_s)
        if t.size < 3:
            continue
        # Odometry integrated over each window (zero-order hold) vs ground-truth displacement.
        dt_odo = np.diff(odo[:, 0], append=odo[-1, 0])
        cum_d = np.concatenate([[0], np.cumsum(odo[:, 1] * dt_odo)])
        cum_h = np.concatenate([[0], np.cumsum(odo[:, 2] * dt_odo)])
        tt = np.concatenate([odo[:, 0], [odo[-1, 0]]])
        d_odo = np.diff(np.interp(t, tt, cum_d))
        h_odo = np.diff(np.interp(t, tt, cum_h))
        g = _gt_at(gt, t)
        d_gt = np.hypot(np.diff(g[:, 0]), np.diff(g[:, 1]))
        h_gt = wrap_angle(np.diff(np.unwrap(g[:, 2])))
        ev.append(np.abs(d_odo) - d_gt)
        ew.append(wrap_angle(h_odo - h_gt))
        m = data.measurements[r]
        m = m[m[:, 1] <= N_ROBOTS]
        m = m[(m[:, 0] > gt[0, 0]) & (m[:, 0] < gt[-1, 0])]
        if m.size:
            me = _gt_at(gt, m[:, 0])
            other = np.empty((m.shape[0], 3))
            for s in range(1, N_ROBOTS + 1):
                k = m[:, 1] == s
                if k.any():
                    other[k] = _gt_at(data.groundtruth[s - 1], m[k, 0])
            dx, dy = other[:, 0] - me[:, 0], other[:, 1] - me[:, 1]
            er.append(m[:, 2] - np.hypot(dx, dy))
            eb.append(wrap_angle(m[:, 3] - (np.arctan2(dy, dx) - me[:, 2])))

    def mad(e):
        e = np.concatenate(e)
        return 1.4826 * np.median(np.abs(e - np.median(e)))

    def var_robust(e):
        return mad(e) ** 2

    return {
        "q_v": var_robust(ev) / window_s,
        "q_omega": var_robust(ew) / window_s,
        "range_m": mad(er),
        "bearing_rad": mad(eb),
    }


@dataclass
class MRCLAMResult:
    """Per-robot accuracy of dead reckoning and of the cooperative EKF.

    Attributes
    ----------
    rmse_dead_reckoning_m, rmse_ekf_m : numpy.ndarray, shape (5,)
        Root-mean-square x-y position error against the ground truth (m).
    nees_mean : numpy.ndarray, shape (5,)
        Time-averaged x-y NEES of the EKF (2 dof; 2 for a consistent filter).
    noise : dict
        Parameters used (``q_v`` m^2/s, ``q_omega`` rad^2/s, range m, bearing rad, fix noise).
    settings : dict
        Fix robot, fix interval (s), duration (s), time step (s), landmarks, seed, counts.
    """

    rmse_dead_reckoning_m: np.ndarray
    rmse_ekf_m: np.ndarray
    nees_mean: np.ndarray
    noise: dict
    settings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (robots numbered 1-5 as in the data set)."""
        robots = [
            {"robot": r + 1, "rmse_dead_reckoning_m": float(self.rmse_dead_reckoning_m[r]),
             "rmse_ekf_m": float(self.rmse_ekf_m[r]), "nees_mean": float(self.nees_mean[r])}
            for r in range(len(self.rmse_ekf_m))
        ]
        return {"robots": robots, "noise": {k: float(v) for k, v in self.noise.items()},
                "settings": self.settings}

    def table(self) -> str:
        """Plain-text table, one line per robot."""
        lines = [f"{'robot':>5} {'RMSE dead reckoning (m)':>24} {'RMSE EKF (m)':>13} {'mean NEES':>10}"]
        for r in range(len(self.rmse_ekf_m)):
            lines.append(f"{r + 1:>5} {self.rmse_dead_reckoning_m[r]:>24.3f} "
                         f"{self.rmse_ekf_m[r]:>13.3f} {self.nees_mean[r]:>10.2f}")
        return "\n".join(lines)


def run_mrclam(data: MRCLAMData, *, fix_robot=1, fix_interval_s=30.0, duration_s=None,
               start_s=0.0, dt=0.02, landmarks=False, seed=0, noise=None,
               fix_position_m=0.05, fix_heading_rad=float(np.deg2rad(2.0)), functions=None):
    """Run dead reckoning and the cooperative EKF on an MR.CLAM data set.

    Parameters
    ----------
    data : MRCLAMData
    fix_robot : int
        Robot (1-5) given absolute ``[x, y, psi]`` fixes; 0 for none.
    fix_interval_s : float
        Interval between fixes (s), > 0.
    duration_s : float, optional
        Length of the run (s) from the start; default to the end of the data.
    start_s : float
        Offset (s) of the start after the first instant all robots have odometry and ground truth.
    dt : float
        Time step (s) on which odometry is resampled (zero-order hold) and the filter runs.
    landmarks : bool
        Also use the range-bearing rows to the known landmarks.
    seed : int
        Seed of the fix noise.
    noise : dict, optional
        As returned by :func:`estimate_noise` (default: estimated from ``data``).
    fix_position_m, fix_heading_rad : float
        Standard deviations of the synthetic fixes (m, rad).
    functions : platoon.loader.GeneratedFunctions, optional

    Returns
    -------
    MRCLAMResult
    """
    from platoon.ekf import CentralizedEKF

    if not isinstance(data, MRCLAMData):
        raise TypeError(f"data must be an MRCLAMData (see load_mrclam), got {type(data).__name__}")
    if isinstance(fix_robot, bool) or not isinstance(fix_robot, (int, np.integer)) or not 0 <= fix_robot <= N_ROBOTS:
        raise ValueError(f"fix_robot must be an integer in 0..{N_ROBOTS} (0: none), got {fix_robot!r}")
    for name, v in (("fix_interval_s", fix_interval_s), ("dt", dt)):
        if not (np.isscalar(v) and np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
    if duration_s is not None and not (np.isscalar(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive number of seconds or None, got {duration_s!r}")
    if not (np.isscalar(start_s) and start_s >= 0):
        raise ValueError(f"start_s must be >= 0 (s), got {start_s!r}")
    if noise is None:
        noise = estimate_noise(data)
    rng = np.random.default_rng(seed)

    t0 = max(max(o[0, 0] for o in data.odometry), max(g[0, 0] for g in data.groundtruth)) + start_s
    t1 = min(min(o[-1, 0] for o in data.odometry), min(g[-1, 0] for g in data.groundtruth))
    if duration_s is not None:
        t1 = min(t1, t0 + duration_s)
    steps = int(np.floor((t1 - t0) / dt))
    if steps < 1:
        raise ValueError(f"the run is empty: start_s={start_s} leaves {t1 - t0:.1f} s of data")
    t = t0 + dt * np.arange(steps + 1)
    n = N_ROBOTS
    # Inputs on the grid: the last odometry sample at or before each step's start.
    u = np.zeros((steps, n, 2))
    truth = np.zeros((steps + 1, n, 4))
    for r in range(n):
        odo = data.odometry[r]
        k = np.clip(np.searchsorted(odo[:, 0], t[:-1], side="right") - 1, 0, None)
        u[:, r] = odo[k, 1:3]
        g = _gt_at(data.groundtruth[r], t)
        truth[:, r, [0, 1, 3]] = g
    # Measurements binned to the step that ends at or after their time.
    rows = {"b": [], "i": [], "j": [], "y": [], "step": []}
    lrows = {"i": [], "pos": [], "y": [], "step": []}
    for r in range(n):
        m = data.measurements[r]
        m = m[(m[:, 0] > t0) & (m[:, 0] <= t[-1])]
        step = np.ceil((m[:, 0] - t0) / dt - 1e-9).astype(int)  # 1..steps
        step = np.clip(step, 1, steps)
        robot = (m[:, 1] <= n) & (m[:, 1] != r + 1)
        rows["i"].append(np.full(robot.sum(), r))
        rows["j"].append(m[robot, 1].astype(int) - 1)
        rows["y"].append(m[robot, 2:4])
        rows["step"].append(step[robot])
        if landmarks:
            lm = (m[:, 1] > n) & np.isin(m[:, 1], list(data.landmarks))
            lrows["i"].append(np.full(lm.sum(), r))
            lrows["pos"].append(np.array([data.landmarks[int(s)] for s in m[lm, 1]]).reshape(-1, 2))
            lrows["y"].append(m[lm, 2:4])
            lrows["step"].append(step[lm])
    ri, rj = np.concatenate(rows["i"]), np.concatenate(rows["j"])
    ry, rs = np.concatenate(rows["y"]), np.concatenate(rows["step"])
    if landmarks:
        li, lpos = np.concatenate(lrows["i"]), np.concatenate(lrows["pos"])
        ly, ls = np.concatenate(lrows["y"]), np.concatenate(lrows["step"])
    else:
        li, lpos, ly, ls = np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
    fix_every = max(1, int(round(fix_interval_s / dt)))

    sn = SensorNoise(gps_position_m=fix_position_m, gps_heading_rad=fix_heading_rad,
                     radar_range_m=noise["range_m"], radar_azimuth_rad=noise["bearing_rad"])
    x0 = truth[0][None].copy()
    P0 = np.broadcast_to(np.diag([1e-4, 1e-4, 1.0, 1e-4]), (1, n, 4, 4))
    kw = dict(q_v=noise["q_v"], q_omega=noise["q_omega"], noise=sn, functions=functions)
    ekf = CentralizedEKF(x0, P0, **kw)
    dr = CentralizedEKF(x0, P0, **kw)
    # Rows sorted by step once; each step takes its slice (no per-row Python work).
    order_r, order_l = np.argsort(rs, kind="stable"), np.argsort(ls, kind="stable")
    ri, rj, ry, rs = ri[order_r], rj[order_r], ry[order_r], rs[order_r]
    li, lpos, ly, ls = li[order_l], lpos[order_l], ly[order_l], ls[order_l]
    br = np.searchsorted(rs, np.arange(steps + 2))
    bl = np.searchsorted(ls, np.arange(steps + 2))
    err_ekf = np.zeros((steps, n))
    err_dr = np.zeros((steps, n))
    nees = np.zeros((steps, n))
    n_fix = 0
    dropped = 0
    for k in range(1, steps + 1):
        ekf.predict(u[k - 1][None], dt, 1)
        dr.predict(u[k - 1][None], dt, 1)
        sr, sl = slice(br[k], br[k + 1]), slice(bl[k], bl[k + 1])
        fix = fix_robot > 0 and k % fix_every == 0
        if fix or sr.start < sr.stop or sl.start < sl.stop:
            kw_m = {}
            if fix:
                g = truth[k, fix_robot - 1, [0, 1, 3]] + rng.standard_normal(3) * np.sqrt(sn.gps_var)
                g[2] = wrap_angle(g[2])
                kw_m.update(gps_b=np.zeros(1, int), gps_agent=np.array([fix_robot - 1]), gps_y=g[None])
                n_fix += 1
            m_r = sr.stop - sr.start
            m_l = sl.stop - sl.start
            meas = Measurements(
                radar2d_b=np.zeros(m_r, int), radar2d_i=ri[sr], radar2d_j=rj[sr], radar2d_y=ry[sr],
                landmark_b=np.zeros(m_l, int), landmark_i=li[sl], landmark_pos=lpos[sl],
                landmark_y=ly[sl], **kw_m)
            info = ekf.update(meas)
            dropped += int(info.dropped.sum())
        err_ekf[k - 1] = np.hypot(*(ekf.x[0, :, :2] - truth[k, :, :2]).T)
        err_dr[k - 1] = np.hypot(*(dr.x[0, :, :2] - truth[k, :, :2]).T)
        nees[k - 1] = ekf.nees_xy(truth[k][None])[0]
    settings = {"data_set": data.name, "fix_robot": int(fix_robot), "fix_interval_s": float(fix_interval_s),
                "duration_s": float(steps * dt), "dt_s": float(dt), "start_s": float(start_s),
                "landmarks": bool(landmarks), "seed": int(seed), "fixes": n_fix,
                "robot_rows": int(ri.size), "landmark_rows": int(li.size), "dropped_rows": dropped}
    used = dict(noise)
    used.update(fix_position_m=fix_position_m, fix_heading_rad=fix_heading_rad)
    return MRCLAMResult(np.sqrt((err_dr**2).mean(0)), np.sqrt((err_ekf**2).mean(0)),
                        nees.mean(0), used, settings)
