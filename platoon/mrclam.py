"""The estimator on real data: the UTIAS MR.CLAM data set (SPEC section 8).

Five ground robots; their model is Eq. 4 without altitude, their robot-to-robot measurements
are the radar's range and azimuth (the generated ``radar2d``). :func:`run_mrclam` runs the
toolkit's :class:`platoon.ekf.CentralizedEKF` unchanged (``B = 1``, ``n = 5``): odometry
``[v, omega]`` as the inputs, robot-to-robot range and bearing as planar radar rows, one robot
given absolute ``[x, y, psi]`` fixes (ground truth plus seeded noise, the GPS rows of Eq. 5) at
a fixed interval, landmarks off by default. ``pz`` is not observed and has no process noise
(``pz' = 0``); its variance stays at its initial value and does not couple to anything.

By default the noise is identified without the ground truth (:func:`identify_noise`: maximum
innovation likelihood on a training window, odometry noise growing with the motion).
Alternatively (:func:`estimate_noise`) it is estimated from the data against the ground truth:
odometry spectral densities from the distance and heading errors accumulated over 1 s windows
(``q = var(error) / 1 s``), range and bearing standard deviations from robust (median absolute
deviation) residuals of the robot-to-robot measurements. The fix noise is chosen
(0.05 m, 2 deg), since the fixes are synthetic.
"""
from __future__ import annotations

import dataclasses
import io
import lzma
import os
import re
import tarfile
import zlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from analysis.checks import check_seed
from platoon.sensors import Measurements, SensorNoise, wrap_angle

if TYPE_CHECKING:
    from platoon.loader import GeneratedFunctions

__all__ = ["MRCLAMData", "MRCLAMResult", "load_mrclam", "estimate_noise", "identify_noise",
           "run_mrclam"]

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

    odometry: list[np.ndarray]
    measurements: list[np.ndarray]
    groundtruth: list[np.ndarray]
    landmarks: dict[int, np.ndarray]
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


def estimate_noise(data: MRCLAMData, window_s: float = 1.0) -> dict:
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


#: Starting point of the identification (not from the ground truth): q_v (m^2/s), q_omega
#: (rad^2/s), range (m), bearing (rad).
IDENTIFY_START = {"q_v": 1e-3, "q_omega": 1e-3, "range_m": 0.1, "bearing_rad": 0.02,
                  "landmark_range_m": 0.1, "landmark_bearing_rad": 0.02}

#: Bounds of the identified parameters (the same order), wide: the data decide.
IDENTIFY_BOUNDS = {"q_v": (1e-8, 1.0), "q_omega": (1e-8, 1.0), "range_m": (1e-3, 2.0),
                   "bearing_rad": (1e-4, 0.5), "landmark_range_m": (1e-3, 2.0),
                   "landmark_bearing_rad": (1e-4, 0.5), "q_v_per_v2": (1e-8, 10.0),
                   "q_omega_per_omega2": (1e-8, 10.0), "q_omega_per_v2": (1e-8, 10.0)}

#: Standard deviations of the synthetic fixes: position (m) and heading (rad).
FIX_POSITION_M = 0.05
FIX_HEADING_RAD = float(np.deg2rad(2.0))

#: Gate of the MR.CLAM runs by default (probability of the chi-square quantile).
DEFAULT_GATE_PROBABILITY = 0.9999

_NOISE_KEYS = ("q_v", "q_omega", "range_m", "bearing_rad")
#: Noise of the landmark rows (their own: landmarks are farther and other targets than robots).
_LANDMARK_KEYS = ("landmark_range_m", "landmark_bearing_rad")


@dataclass
class MRCLAMResult:
    """Per-robot accuracy of dead reckoning and of the cooperative EKF.

    Attributes
    ----------
    rmse_dead_reckoning_m, rmse_ekf_m : numpy.ndarray, shape (5,)
        Root-mean-square x-y position error against the ground truth over the evaluation
        window (m).
    nees_mean : numpy.ndarray, shape (5,)
        Time-averaged x-y NEES of the EKF over the evaluation window (2 for a consistent filter).
    gated_rows : numpy.ndarray of int, shape (5,)
        Measurements (fixes, robot-to-robot and landmark range-bearing) of each observing robot
        that the chi-square gate left out, over the whole run.
    noise : dict
        Parameters used (``q_v`` m^2/s, ``q_omega`` rad^2/s, range m, bearing rad, fix noise).
    settings : dict
        Fix robot, fix interval (s), duration (s), time step (s), landmarks, seed, estimator
        kind, prediction, gate, noise source, training and evaluation windows (s), counts.
    """

    rmse_dead_reckoning_m: np.ndarray
    rmse_ekf_m: np.ndarray
    nees_mean: np.ndarray
    noise: dict
    settings: dict = field(default_factory=dict)
    gated_rows: np.ndarray = field(default_factory=lambda: np.zeros(N_ROBOTS, int))

    def to_dict(self) -> dict:
        """JSON-ready dictionary (robots numbered 1-5 as in the data set)."""
        robots = [
            {"robot": r + 1, "rmse_dead_reckoning_m": float(self.rmse_dead_reckoning_m[r]),
             "rmse_ekf_m": float(self.rmse_ekf_m[r]), "nees_mean": float(self.nees_mean[r]),
             "gated_rows": int(self.gated_rows[r])}
            for r in range(len(self.rmse_ekf_m))
        ]
        noise = {k: (float(v) if isinstance(v, (int, float, np.floating)) else v)
                 for k, v in self.noise.items()}
        return {"robots": robots, "noise": noise, "settings": self.settings}

    def table(self) -> str:
        """Plain-text table, one line per robot."""
        lines = [f"{'robot':>5} {'RMSE dead reckoning (m)':>24} {'RMSE EKF (m)':>13} "
                 f"{'mean NEES':>10} {'gated':>6}"]
        for r in range(len(self.rmse_ekf_m)):
            lines.append(f"{r + 1:>5} {self.rmse_dead_reckoning_m[r]:>24.3f} "
                         f"{self.rmse_ekf_m[r]:>13.3f} {self.nees_mean[r]:>10.2f} "
                         f"{int(self.gated_rows[r]):>6d}")
        return "\n".join(lines)


@dataclass
class _Prepared:
    """Inputs, truth and measurement rows of a run on the filter's time grid (internal)."""

    dt: float
    t: np.ndarray  # (steps + 1,) s
    u: np.ndarray  # (steps, n, 2) odometry, zero-order hold
    truth: np.ndarray  # (steps + 1, n, 4)
    ri: np.ndarray  # robot-to-robot rows, sorted by step: observer, observed, [range, bearing]
    rj: np.ndarray
    ry: np.ndarray
    rs: np.ndarray
    li: np.ndarray  # landmark rows: observer, landmark position, [range, bearing], step
    lpos: np.ndarray
    ly: np.ndarray
    ls: np.ndarray
    fix_robot: int
    fix_steps: np.ndarray  # (f,) steps with a fix
    fix_y: np.ndarray  # (f, 3) the fixes (ground truth plus seeded noise)

    @property
    def steps(self) -> int:
        return self.u.shape[0]

    def bounds(self):
        """Per step k, the slices of its robot and landmark rows."""
        br = np.searchsorted(self.rs, np.arange(self.steps + 2))
        bl = np.searchsorted(self.ls, np.arange(self.steps + 2))
        return br, bl

    def without(self, drop_r, drop_l) -> "_Prepared":
        """The same run without the robot rows ``drop_r`` and landmark rows ``drop_l`` (bool)."""
        kr, kl = ~drop_r, ~drop_l
        return dataclasses.replace(self, ri=self.ri[kr], rj=self.rj[kr], ry=self.ry[kr], rs=self.rs[kr],
                                   li=self.li[kl], lpos=self.lpos[kl], ly=self.ly[kl], ls=self.ls[kl])


def _check_run_options(fix_robot, fix_interval_s, dt, duration_s, start_s, train_fraction):
    if isinstance(fix_robot, bool) or not isinstance(fix_robot, (int, np.integer)) or not 0 <= fix_robot <= N_ROBOTS:
        raise ValueError(f"fix_robot must be an integer in 0..{N_ROBOTS} (0: no robot gets fixes), "
                         f"got {fix_robot!r}")
    for name, v in (("fix_interval_s", fix_interval_s), ("dt", dt)):
        if isinstance(v, bool) or not (np.isscalar(v) and np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
    if duration_s is not None and not (np.isscalar(duration_s) and np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive number of seconds or None, got {duration_s!r}")
    if not (np.isscalar(start_s) and np.isfinite(start_s) and start_s >= 0):
        raise ValueError(f"start_s must be >= 0 (s), got {start_s!r}")
    if not (np.isscalar(train_fraction) and np.isfinite(train_fraction) and 0 <= train_fraction < 1):
        raise ValueError(f"train_fraction must be in [0, 1), got {train_fraction!r}")


def _prepare(data, *, fix_robot, fix_interval_s, duration_s, start_s, dt, landmarks, seed,
             fix_position_m, fix_heading_rad, landmark_interval_s=0.0) -> _Prepared:
    rng = np.random.default_rng(seed)
    t0 = max(max(o[0, 0] for o in data.odometry), max(g[0, 0] for g in data.groundtruth)) + start_s
    t1 = min(min(o[-1, 0] for o in data.odometry), min(g[-1, 0] for g in data.groundtruth))
    if duration_s is not None:
        t1 = min(t1, t0 + duration_s)
    steps = int(np.floor((t1 - t0) / dt + 1e-9))
    if steps < 1:
        raise ValueError(f"the run is empty: start_s={start_s} leaves {t1 - t0:.1f} s of data")
    t = t0 + dt * np.arange(steps + 1)
    n = N_ROBOTS
    # Inputs on the grid: the mean over each step of the odometry held from sample to sample
    # (zero-order hold), so that a coarse grid flies the distance and the turn the robot did.
    u = np.zeros((steps, n, 2))
    truth = np.zeros((steps + 1, n, 4))
    for r in range(n):
        odo = data.odometry[r]
        tt = np.concatenate([odo[:, 0], [max(odo[-1, 0], t[-1])]])
        cum = np.vstack([np.zeros((1, 2)), np.cumsum(odo[:, 1:3] * np.diff(tt)[:, None], axis=0)])
        at = np.column_stack([np.interp(t, tt, cum[:, c]) for c in range(2)])
        u[:, r] = np.diff(at, axis=0) / dt
        truth[:, r, [0, 1, 3]] = _gt_at(data.groundtruth[r], t)
    # Measurements binned to the step that ends at or after their time.
    rows = {"i": [], "j": [], "y": [], "step": []}
    lrows = {"i": [], "pos": [], "y": [], "step": []}
    for r in range(n):
        m = data.measurements[r]
        m = m[(m[:, 0] > t0) & (m[:, 0] <= t[-1])]
        step = np.clip(np.ceil((m[:, 0] - t0) / dt - 1e-9).astype(int), 1, steps)
        robot = (m[:, 1] <= n) & (m[:, 1] != r + 1)
        rows["i"].append(np.full(robot.sum(), r))
        rows["j"].append(m[robot, 1].astype(int) - 1)
        rows["y"].append(m[robot, 2:4])
        rows["step"].append(step[robot])
        if landmarks:
            lm = (m[:, 1] > n) & np.isin(m[:, 1], list(data.landmarks))
            if landmark_interval_s > 0 and lm.any():
                # The first sighting of each landmark in each interval (see run_mrclam).
                k = np.flatnonzero(lm)
                _, first = np.unique(np.column_stack([m[k, 1], np.floor((m[k, 0] - t0) / landmark_interval_s)]),
                                     axis=0, return_index=True)
                lm = np.zeros_like(lm)
                lm[k[first]] = True
            lrows["i"].append(np.full(lm.sum(), r))
            lrows["pos"].append(np.array([data.landmarks[int(s)] for s in m[lm, 1]]).reshape(-1, 2))
            lrows["y"].append(m[lm, 2:4])
            lrows["step"].append(step[lm])
    ri, rj = np.concatenate(rows["i"]), np.concatenate(rows["j"])
    ry, rs = np.concatenate(rows["y"]).reshape(-1, 2), np.concatenate(rows["step"])
    if landmarks:
        li, lpos = np.concatenate(lrows["i"]), np.concatenate(lrows["pos"]).reshape(-1, 2)
        ly, ls = np.concatenate(lrows["y"]).reshape(-1, 2), np.concatenate(lrows["step"])
    else:
        li, lpos, ly, ls = np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
    o_r, o_l = np.argsort(rs, kind="stable"), np.argsort(ls, kind="stable")
    fix_every = max(1, int(round(fix_interval_s / dt)))
    fix_steps = np.arange(fix_every, steps + 1, fix_every) if fix_robot > 0 else np.zeros(0, int)
    std = np.array([fix_position_m, fix_position_m, fix_heading_rad])
    fix_y = np.zeros((fix_steps.size, 3))
    if fix_steps.size:
        fix_y = truth[fix_steps, fix_robot - 1][:, [0, 1, 3]] + rng.standard_normal((fix_steps.size, 3)) * std
        fix_y[:, 2] = wrap_angle(fix_y[:, 2])
    return _Prepared(dt, t, u, truth, ri[o_r], rj[o_r], ry[o_r], rs[o_r], li[o_l], lpos[o_l],
                     ly[o_l], ls[o_l], int(fix_robot), fix_steps, fix_y)


def _loglik_batch(prep: _Prepared, noise: dict, q: np.ndarray, *, stop_step, functions=None,
                  fix_position_m=0.05, fix_heading_rad=FIX_HEADING_RAD, **ekf_options) -> np.ndarray:
    """Training log-likelihood of ``B`` filters at once, each its own odometry noise.

    The sensor noise of ``noise`` is shared; ``q`` (B, n, 2) holds each filter's per-robot
    ``[q_v, q_omega]`` (m^2/s, rad^2/s). The filters are independent estimators of one batch
    (the same rows for each), so entry ``b`` equals :func:`_filter`'s ``loglik`` at ``q[b]``
    (tested); one pass costs little more than one filter. Needs the exact prediction.
    """
    from platoon.ekf import CentralizedEKF

    n = N_ROBOTS
    B = q.shape[0]
    sn = SensorNoise(gps_position_m=fix_position_m, gps_heading_rad=fix_heading_rad,
                     radar_range_m=noise["range_m"], radar_azimuth_rad=noise["bearing_rad"])
    sn_l = dataclasses.replace(sn, radar_range_m=noise.get("landmark_range_m", noise["range_m"]),
                               radar_azimuth_rad=noise.get("landmark_bearing_rad", noise["bearing_rad"]))
    x0 = np.repeat(prep.truth[0][None], B, axis=0)
    P0 = np.broadcast_to(np.diag([1e-4, 1e-4, 1.0, 1e-4]), (B, n, 4, 4))
    ekf = CentralizedEKF(x0, P0, q_v=float(q[..., 0].mean()), q_omega=float(q[..., 1].mean()),
                         noise=sn, functions=functions, **ekf_options)
    if ekf.prediction != "exact":
        raise ValueError("per-robot odometry noise needs prediction='exact'")
    ekf.q = np.ascontiguousarray(q.reshape(B * n, 2), dtype=float)
    br, bl = prep.bounds()
    fix_at = np.full(prep.steps + 2, -1)
    fix_at[prep.fix_steps] = np.arange(prep.fix_steps.size)
    loglik = np.zeros(B)
    bb = np.arange(B)
    for k in range(1, int(stop_step) + 1):
        ekf.predict(np.repeat(prep.u[k - 1][None], B, axis=0), prep.dt, 1)
        sr, sl = slice(br[k], br[k + 1]), slice(bl[k], bl[k + 1])
        f = fix_at[k]
        m_r, m_l = sr.stop - sr.start, sl.stop - sl.start
        if f >= 0 or m_r:
            kw_m = {}
            if f >= 0:
                kw_m.update(gps_b=bb, gps_agent=np.full(B, prep.fix_robot - 1),
                            gps_y=np.repeat(prep.fix_y[f][None], B, axis=0))
            info = ekf.update(Measurements(radar2d_b=np.repeat(bb, m_r), radar2d_i=np.tile(prep.ri[sr], B),
                                           radar2d_j=np.tile(prep.rj[sr], B),
                                           radar2d_y=np.tile(prep.ry[sr], (B, 1)), **kw_m))
            loglik += info.loglik
        if m_l:
            ekf.noise = sn_l
            info = ekf.update(Measurements(landmark_b=np.repeat(bb, m_l), landmark_i=np.tile(prep.li[sl], B),
                                           landmark_pos=np.tile(prep.lpos[sl], (B, 1)),
                                           landmark_y=np.tile(prep.ly[sl], (B, 1))))
            ekf.noise = sn
            loglik += info.loglik
    return loglik


def _set_odometry_q(ekf, noise, q, u0) -> bool:
    """Per-robot or motion-dependent odometry noise into ``ekf`` (B = 1); True if motion-dependent.

    The generated closed-form prediction takes one ``[q_v, q_omega]`` row per slot; the
    motion-dependent rows are refreshed in place each step (the prediction's call plan holds
    the array).
    """
    motion = _MOTION_KEYS[0] in noise
    if not (motion or np.ptp(q, axis=0).any()):
        return False
    if ekf.prediction != "exact":
        raise ValueError("per-robot or motion-dependent odometry noise needs prediction='exact' "
                         "(the Euler prediction takes one q_v, q_omega for all robots)")
    ekf.q = _motion_q(noise, u0) if motion else q
    return motion


def _filter(prep: _Prepared, noise: dict, *, stop_step=None, record=True, functions=None,
            fix_position_m=0.05, fix_heading_rad=FIX_HEADING_RAD, **ekf_options) -> dict:
    """Run the EKF (and dead reckoning when ``record``) over steps 1..stop_step."""
    from platoon.ekf import CentralizedEKF

    n = N_ROBOTS
    steps = prep.steps if stop_step is None else int(stop_step)
    sn = SensorNoise(gps_position_m=fix_position_m, gps_heading_rad=fix_heading_rad,
                     radar_range_m=noise["range_m"], radar_azimuth_rad=noise["bearing_rad"])
    sn_l = dataclasses.replace(sn, radar_range_m=noise.get("landmark_range_m", noise["range_m"]),
                               radar_azimuth_rad=noise.get("landmark_bearing_rad", noise["bearing_rad"]))
    x0 = prep.truth[0][None].copy()
    P0 = np.broadcast_to(np.diag([1e-4, 1e-4, 1.0, 1e-4]), (1, n, 4, 4))
    q = _odometry_q(noise, n)  # (n, 2): per robot [q_v, q_omega]
    kw = dict(q_v=float(q[:, 0].mean()), q_omega=float(q[:, 1].mean()), noise=sn, functions=functions)
    ekf = CentralizedEKF(x0, P0, **kw, **ekf_options)
    motion = _set_odometry_q(ekf, noise, q, prep.u[0])
    dr = CentralizedEKF(x0, P0, **kw) if record else None
    br, bl = prep.bounds()
    fix_at = np.full(prep.steps + 2, -1)
    fix_at[prep.fix_steps] = np.arange(prep.fix_steps.size)
    x_rec = np.zeros((steps, n, 2))
    dr_rec = np.zeros((steps, n, 2))
    P_rec = np.zeros((steps, n, 2, 2))
    gated_r = np.zeros(prep.ri.size, bool)
    gated_l = np.zeros(prep.li.size, bool)
    gated_fix = 0
    loglik = 0.0
    dropped = 0
    zero = np.zeros(1, int)
    for k in range(1, steps + 1):
        if motion:
            np.copyto(ekf.q, _motion_q(noise, prep.u[k - 1]))
        ekf.predict(prep.u[k - 1][None], prep.dt, 1)
        if record:
            dr.predict(prep.u[k - 1][None], prep.dt, 1)
        sr, sl = slice(br[k], br[k + 1]), slice(bl[k], bl[k + 1])
        f = fix_at[k]
        if f >= 0 or sr.start < sr.stop or sl.start < sl.stop:
            kw_m = {}
            if f >= 0:
                kw_m.update(gps_b=zero, gps_agent=np.array([prep.fix_robot - 1]), gps_y=prep.fix_y[f][None])
            m_r, m_l = sr.stop - sr.start, sl.stop - sl.start
            if f >= 0 or m_r:
                meas = Measurements(radar2d_b=np.zeros(m_r, int), radar2d_i=prep.ri[sr],
                                    radar2d_j=prep.rj[sr], radar2d_y=prep.ry[sr], **kw_m)
                info = ekf.update(meas)
                dropped += int(info.dropped.sum())
                loglik += float(np.sum(info.loglik))
                if m_r:
                    gated_r[sr] = info.gated_rows["radar2d"]
                if f >= 0:
                    gated_fix += int(np.sum(info.gated_rows["gps"]))
            if m_l:
                # The landmark rows have their own noise: a second update of the same step
                # (independent noises: the same posterior as one joint update).
                ekf.noise = sn_l
                info = ekf.update(Measurements(landmark_b=np.zeros(m_l, int), landmark_i=prep.li[sl],
                                               landmark_pos=prep.lpos[sl], landmark_y=prep.ly[sl]))
                ekf.noise = sn
                dropped += int(info.dropped.sum())
                loglik += float(np.sum(info.loglik))
                gated_l[sl] = info.gated_rows["landmark"]
        if record:
            x_rec[k - 1] = ekf.x[0, :, :2]
            P_rec[k - 1] = ekf.P[0].reshape(n, 4, n, 4)[np.arange(n), :2, np.arange(n), :2]
            dr_rec[k - 1] = dr.x[0, :, :2]
    gated = np.bincount(prep.ri[gated_r], minlength=n) + np.bincount(prep.li[gated_l], minlength=n)
    if prep.fix_robot > 0:
        gated[prep.fix_robot - 1] += gated_fix
    return {"x": x_rec, "dr": dr_rec, "P": P_rec, "loglik": loglik, "gated": gated,
            "gated_r": gated_r, "gated_l": gated_l, "dropped": dropped, "steps": steps}


def _noise_from_theta(theta, keys=_NOISE_KEYS):
    """Noise dict of log-parameters; keys ``q_v_1..`` / ``q_omega_1..`` become per-robot lists."""
    out, per = {}, {"q_v": {}, "q_omega": {}}
    for k, t in zip(keys, theta):
        m = re.fullmatch(r"(q_v|q_omega)_(\d+)", k)
        if m:
            per[m.group(1)][int(m.group(2))] = float(np.exp(t))
        else:
            out[k] = float(np.exp(t))
    for k, d in per.items():
        if d:
            out[k] = [d[r] for r in sorted(d)]
    return out


#: Motion-dependent odometry noise (``odometry="motion"``): q_v += a v^2, q_omega += b omega^2
#: + c v^2, the coefficients in s (the velocity-proportional error of a wheel odometry).
_MOTION_KEYS = ("q_v_per_v2", "q_omega_per_omega2", "q_omega_per_v2")


def _motion_q(noise, u) -> np.ndarray:
    """Per robot ``[q_v, q_omega]`` (m^2/s, rad^2/s), shape (n, 2), at inputs ``u`` (n, 2)."""
    v2, w2 = u[:, 0] ** 2, u[:, 1] ** 2
    return np.column_stack([noise["q_v"] + noise["q_v_per_v2"] * v2,
                            noise["q_omega"] + noise["q_omega_per_omega2"] * w2 + noise["q_omega_per_v2"] * v2])


def _odometry_q(noise, n) -> np.ndarray:
    """Per robot ``[q_v, q_omega]`` (m^2/s, rad^2/s), shape (n, 2), from shared or per-robot values."""
    return np.column_stack([np.broadcast_to(np.asarray(noise[k], float), (n,)) for k in ("q_v", "q_omega")])


def identify_noise(data: MRCLAMData, *, train_fraction: float = 0.2, fix_robot: int = 1,
                   fix_interval_s: float = 30.0, duration_s: float | None = None,
                   start_s: float = 0.0, dt: float = 0.05, landmarks: bool = False, seed: int = 0,
                   kind: str | None = None, prediction: str = "exact",
                   max_evaluations: int = 150, odometry: str | None = None,
                   functions: GeneratedFunctions | None = None) -> dict:
    """Noise parameters that maximize the innovation likelihood on a training window.

    The log-likelihood of the innovations, ``sum_k -1/2 (nu_k^T S_k^-1 nu_k + log det 2 pi S_k)``
    over the updates of the first ``train_fraction`` of the run (``UpdateInfo.loglik``), is
    maximized over ``log q_v, log q_omega, log sigma_range, log sigma_bearing`` by L-BFGS-B
    (``scipy.optimize.minimize``), from :data:`IDENTIFY_START` (not from the ground truth,
    which is used only to report errors). The fit uses every row, without a gate: a likelihood
    over the rows a gate keeps is degenerate (a filter sure enough to gate everything would
    win), and refitting without the rows a first fit gates makes the noise smaller and the
    gate then rejects good rows (measured on dataset 6). With landmarks their rows get their
    own range and bearing noise (six parameters).

    Parameters
    ----------
    data : MRCLAMData
    train_fraction : float
        Share of the run (from its start) used for the fit, in (0, 1).
    fix_robot, fix_interval_s, duration_s, start_s, dt, landmarks, seed
        As :func:`run_mrclam`.
    kind : str, optional
        Estimator kind (``"ekf"``, ``"oc-ekf"``, ``"invariant"``); default the scenarios' default.
    prediction : str
        ``"exact"`` or ``"euler"``.
    max_evaluations : int
        Likelihood evaluations of each fit (each a filter run over the training window).
    odometry : {"motion", "shared", "per-robot"}, optional
        Model of the odometry noise. ``"shared"``: one ``q_v``, ``q_omega`` for all robots.
        ``"motion"`` (exact prediction only): the shared fit, then a fit from it of
        ``q_v + a v^2`` and ``q_omega + b omega^2 + c v^2`` at each step's inputs (keys
        ``q_v_per_v2``, ``q_omega_per_omega2``, ``q_omega_per_v2``, in s; the error of a wheel
        odometry grows with the motion, as in the odometry motion model of Thrun, Burgard and
        Fox, Probabilistic Robotics, 2005, Sec. 5.4), kept when its likelihood is at least the
        shared one's. ``"per-robot"`` (exact prediction only): each robot its own ``q_v``,
        ``q_omega`` (sensor noise shared), fitted from the shared fit (``2 n + 2`` parameters,
        ``2 n + 4`` with landmarks; the odometry part of the gradient from one batched pass of
        ``2 n + 1`` filters). Default: ``"motion"`` with the exact prediction, else
        ``"shared"``. On dataset 6 the motion model raises the training log-likelihood from
        2505 to 2739 (2571 to 2927 with landmarks); per-robot raises it to 2624 (and the
        evaluation window's innovation likelihood from 4187 to 4956), yet its RMSE against
        the ground truth is worse (0.55-0.94 m, NEES 6-10: the relative rows dominate the
        likelihood and do not see the drift of the whole group; the robots' motion differs
        between the training window and the rest), so it is not the default.
    functions : platoon.loader.GeneratedFunctions, optional

    Returns
    -------
    dict
        ``q_v`` (m^2/s), ``q_omega`` (rad^2/s) (lists of one value per robot when per-robot),
        ``range_m`` (m), ``bearing_rad`` (rad) of the
        robot-to-robot rows, ``landmark_range_m`` (m), ``landmark_bearing_rad`` (rad) of the
        landmark rows (with ``landmarks``), and ``loglik`` (the maximum), ``evaluations``,
        ``train_s`` (s).
    """
    if not isinstance(data, MRCLAMData):
        raise TypeError(f"data must be an MRCLAMData (see load_mrclam), got {type(data).__name__}")
    _check_run_options(fix_robot, fix_interval_s, dt, duration_s, start_s, train_fraction)
    if train_fraction <= 0:
        raise ValueError(f"train_fraction must be in (0, 1) to identify the noise, got {train_fraction!r}")
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, (int, np.integer)) or max_evaluations < 5:
        raise ValueError(f"max_evaluations must be an integer >= 5, got {max_evaluations!r}")
    options = _estimator_options(kind, prediction, "off")
    odometry = _check_odometry(odometry, options["prediction"])
    prep = _prepare(data, fix_robot=fix_robot, fix_interval_s=fix_interval_s, duration_s=duration_s,
                    start_s=start_s, dt=dt, landmarks=landmarks, seed=seed, fix_position_m=0.05,
                    fix_heading_rad=FIX_HEADING_RAD)
    return _identify(prep, train_fraction, options, max_evaluations, functions, odometry)


def _identify(prep: _Prepared, train_fraction, options, max_evaluations, functions,
              odometry="shared") -> dict:
    """:func:`identify_noise` on a prepared run."""
    from scipy.optimize import minimize

    k_train = max(1, int(round(train_fraction * prep.steps)))
    keys = _NOISE_KEYS + (_LANDMARK_KEYS if prep.li.size else ())
    plain = {**options, "gate_probability": "off"}
    evaluations = 0

    def fit(names, theta0, budget):
        """Maximum of the likelihood over the log-parameters ``names``, from ``theta0``."""
        nonlocal evaluations
        lo, hi = _log_bounds(names)

        def cost(theta):
            nonlocal evaluations
            evaluations += 1
            theta = np.clip(theta, lo, hi)
            try:
                out = _filter(prep, _noise_from_theta(theta, names), stop_step=k_train, record=False,
                              functions=functions, **plain)
            except (np.linalg.LinAlgError, ValueError):  # a covariance lost: not a candidate
                return 1e12
            return -out["loglik"] if np.isfinite(out["loglik"]) else 1e12

        # Quasi-Newton on the log-parameters, forward-difference gradient: the likelihood is
        # smooth (no gate inside a fit) but has a long ridge (turn-rate noise against bearing
        # noise) along which a simplex method stalls.
        res = minimize(cost, theta0, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                       options={"maxfun": int(budget), "eps": 1e-3, "ftol": 1e-6})
        return np.clip(res.x, lo, hi), -float(res.fun)

    theta0 = np.log([IDENTIFY_START[k] for k in keys])
    theta, ll = fit(keys, theta0, max_evaluations)
    noise = _noise_from_theta(theta, keys)
    if odometry == "per-robot":
        # Each robot's odometry its own q_v, q_omega (sensor noise shared), from the shared fit:
        # the shared model is a point of this one, so the maximum can only rise. The gradient in
        # the 2 n odometry parameters comes from one batched pass of 2 n + 1 filters (forward
        # differences, the same step as the shared fit's), the sensor parameters' from one
        # filter each.
        n = prep.u.shape[1]
        names = tuple(f"q_{c}_{r + 1}" for c in ("v", "omega") for r in range(n)) + keys[2:]
        lo, hi = _log_bounds(names)
        eps = 1e-3
        m = len(names)

        def cost_grad(theta):
            nonlocal evaluations
            theta = np.clip(theta, lo, hi)
            sensor = _noise_from_theta(theta[2 * n:], keys[2:])
            lq = theta[:2 * n].reshape(2, n).T  # (n, 2) log [q_v, q_omega]
            Q = np.repeat(lq[None], 2 * n + 1, axis=0)
            for c in range(2 * n):
                Q[c + 1, c % n, c // n] += eps
            try:
                ll_q = _loglik_batch(prep, sensor, np.exp(Q), stop_step=k_train, functions=functions, **plain)
                ll_s = []
                for c in range(2 * n, m):
                    th = theta.copy()
                    th[c] += eps
                    ll_s.append(_filter(prep, _noise_from_theta(th, names), stop_step=k_train,
                                        record=False, functions=functions, **plain)["loglik"])
            except (np.linalg.LinAlgError, ValueError):  # a covariance lost: not a candidate
                return 1e12, np.zeros(m)
            evaluations += m + 1
            f0 = ll_q[0]
            if not np.isfinite(f0):
                return 1e12, np.zeros(m)
            g = (np.concatenate([ll_q[1:], ll_s]) - f0) / eps
            return -f0, np.where(np.isfinite(g), -g, 0.0)

        theta0 = np.concatenate([np.full(n, theta[0]), np.full(n, theta[1]), theta[2:]])
        res = minimize(cost_grad, theta0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                       options={"maxfun": max(5, int(max_evaluations) // 2), "ftol": 1e-6})
        if -float(res.fun) >= ll:
            noise, ll = _noise_from_theta(np.clip(res.x, lo, hi), names), -float(res.fun)
    if odometry == "motion":
        # From the shared fit: half of each q from a floor, half from the motion terms at the
        # training window's mean squared inputs (odometry only); kept when the likelihood rises.
        u = prep.u[:k_train]
        v2, w2 = float(np.mean(u[..., 0] ** 2)), float(np.mean(u[..., 1] ** 2))
        qv, qw = np.exp(theta[:2])
        names = keys[:2] + _MOTION_KEYS + keys[2:]
        start = np.log([qv / 2, qw / 2, qv / 2 / max(v2, 1e-6), qw / 4 / max(w2, 1e-6),
                        qw / 4 / max(v2, 1e-6)])
        lo, hi = _log_bounds(names)
        theta0 = np.clip(np.concatenate([start[:2], start[2:], theta[2:]]), lo, hi)
        theta3, ll3 = fit(names, theta0, max_evaluations)
        if ll3 >= ll:
            noise, ll = _noise_from_theta(theta3, names), ll3
    noise.update(loglik=ll, evaluations=evaluations, train_s=k_train * prep.dt)
    return noise


def _log_bounds(keys):
    """Log of :data:`IDENTIFY_BOUNDS` of ``keys`` (per-robot keys bounded as the shared one)."""
    base = [re.sub(r"_\d+$", "", k) for k in keys]
    return (np.log([IDENTIFY_BOUNDS[k][0] for k in base]), np.log([IDENTIFY_BOUNDS[k][1] for k in base]))


def _estimator_options(kind, prediction, gate_probability) -> dict:
    """Keyword arguments of :class:`platoon.ekf.CentralizedEKF` for the estimator settings.

    Validated as the scenario keys ``estimator.kind``, ``estimator.prediction`` and
    ``estimator.gate_probability`` are (one rule, one message); ``kind=None`` is their default.
    """
    from platoon.config import EstimatorConfig

    kind = EstimatorConfig().kind if kind is None else kind
    cfg = EstimatorConfig(kind=kind, prediction=prediction, gate_probability=gate_probability)
    return {"kind": cfg.kind, "prediction": cfg.prediction, "gate_probability": cfg.gate_probability}


def _check_odometry(odometry, prediction) -> str:
    """``odometry`` of the identification, checked, None resolved (motion with exact, else shared)."""
    if odometry is None:
        return "motion" if prediction == "exact" else "shared"
    if odometry not in ("per-robot", "shared", "motion"):
        raise ValueError(f"odometry must be 'shared', 'per-robot' or 'motion', got {odometry!r}")
    if odometry != "shared" and prediction != "exact":
        raise ValueError(f"odometry={odometry!r} needs prediction='exact' (the Euler prediction "
                         f"takes one q_v, q_omega for all robots), got prediction={prediction!r}; "
                         f"use odometry='shared'")
    return odometry


def _check_noise(noise) -> None:
    """``noise`` of :func:`run_mrclam`: a dict of positive numbers, "identify" or "ground-truth"."""
    if isinstance(noise, str) and noise not in ("identify", "ground-truth"):
        raise ValueError(f"noise must be a dict, 'identify' or 'ground-truth', got {noise!r}")
    if isinstance(noise, dict):
        missing = [k for k in _NOISE_KEYS if k not in noise]
        if missing:
            raise ValueError(f"noise lacks {', '.join(missing)} (expected {', '.join(_NOISE_KEYS)})")
        for k in _NOISE_KEYS:
            v = noise[k]
            if k in ("q_v", "q_omega") and isinstance(v, (list, tuple, np.ndarray)):
                a = np.asarray(v, dtype=float) if all(not isinstance(e, bool) for e in np.ravel(v)) else None
                if a is None or a.shape != (N_ROBOTS,) or not (np.isfinite(a).all() and (a > 0).all()):
                    raise ValueError(f"noise[{k!r}] must be a positive number or {N_ROBOTS} positive "
                                     f"numbers (one per robot), got {v!r}")
                continue
            if isinstance(v, bool) or not (np.isscalar(v) and np.isfinite(v) and v > 0):
                raise ValueError(f"noise[{k!r}] must be a positive number, got {v!r}")
    elif noise is not None and not isinstance(noise, str):
        raise TypeError(f"noise must be a dict, 'identify' or 'ground-truth', got {type(noise).__name__}")


def run_mrclam(data: MRCLAMData, *, fix_robot: int = 1, fix_interval_s: float = 30.0,
               duration_s: float | None = None, start_s: float = 0.0, dt: float = 0.05,
               landmarks: bool = False, seed: int = 0, noise: dict | str | None = "identify",
               train_fraction: float = 0.2, kind: str | None = None, prediction: str = "exact",
               gate_probability: float | str = DEFAULT_GATE_PROBABILITY,
               fix_position_m: float = 0.05, fix_heading_rad: float = FIX_HEADING_RAD,
               max_evaluations: int = 150, landmark_interval_s: float = 10.0,
               odometry: str | None = None, functions: GeneratedFunctions | None = None) -> MRCLAMResult:
    """Run dead reckoning and the cooperative EKF on an MR.CLAM data set.

    The run is split in a training window (the first ``train_fraction`` of it) and an
    evaluation window (the rest): with ``noise="identify"`` the noise is fitted on the first
    (:func:`identify_noise`) and the errors and NEES are reported on the second only.

    Parameters
    ----------
    data : MRCLAMData
    fix_robot : int
        Robot (1-5) given absolute ``[x, y, psi]`` fixes; 0: no robot gets fixes (the filter
        starts at the ground truth and then only has odometry and relative measurements, and
        landmarks with ``landmarks``).
    fix_interval_s : float
        Interval between fixes (s), > 0.
    duration_s : float, optional
        Length of the run (s) from the start; default to the end of the data.
    start_s : float
        Offset (s) of the start after the first instant all robots have odometry and ground truth.
    dt : float
        Time step (s) of the filter: the odometry (zero-order hold between its samples) is
        averaged over each step and the measurements are used at the end of their step.
        Default 0.05 s: on dataset 6 the training likelihood of the same rows is higher than
        with 0.1 s (2761 against 2739, 2977 against 2927 with landmarks; the measurements are
        used closer to their time), at twice the cost.
    landmarks : bool
        Also use the range-bearing rows to the known landmarks.
    seed : int
        Seed of the fix noise (0 .. 2**64 - 1).
    noise : dict or {"identify", "ground-truth"}, optional
        Noise parameters (``q_v`` m^2/s, ``q_omega`` rad^2/s, each a number or one per robot
        (needs the exact prediction), ``range_m`` m, ``bearing_rad`` rad; with landmarks also ``landmark_range_m``, ``landmark_bearing_rad``, default the
        robot-to-robot values); ``"identify"`` (default): maximum innovation likelihood on the
        training window;
        ``"ground-truth"`` or None: :func:`estimate_noise` against the ground truth.
    train_fraction : float
        Share of the run used for the identification, in [0, 1) (0: report on the whole run,
        not allowed with ``"identify"``).
    kind : str, optional
        Estimator kind; default the scenarios' default (``EstimatorConfig.kind``).
    prediction : str
        ``"exact"`` or ``"euler"``.
    gate_probability : float or "off"
        Chi-square gate of each measurement.
    fix_position_m, fix_heading_rad : float
        Standard deviations of the synthetic fixes (m, rad).
    max_evaluations : int
        Likelihood evaluations of each fit of the identification.
    odometry : {"motion", "shared", "per-robot"}, optional
        Odometry noise model of the identification (:func:`identify_noise`; default
        ``"motion"`` with the exact prediction, else ``"shared"``).
    landmark_interval_s : float
        With ``landmarks``, use only the first sighting of each landmark by each robot in each
        interval of this length (s); 0: every sighting. Successive sightings of a landmark share
        much of their error, which a white-noise filter counts as independent (overconfident).
        The default 10 s was chosen on dataset 6 alone (mean NEES 2.3-3.4; 8.6-22.6 with every
        sighting, 4.6-11.3 with 1 s, 3.3-6.1 with 3 s, 2.3-4.3 with 5 s).
    functions : platoon.loader.GeneratedFunctions, optional

    Returns
    -------
    MRCLAMResult
    """
    if not isinstance(data, MRCLAMData):
        raise TypeError(f"data must be an MRCLAMData (see load_mrclam), got {type(data).__name__}")
    _check_run_options(fix_robot, fix_interval_s, dt, duration_s, start_s, train_fraction)
    seed = check_seed(seed)
    for name, v in (("fix_position_m", fix_position_m), ("fix_heading_rad", fix_heading_rad)):
        if isinstance(v, bool) or not (np.isscalar(v) and np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive standard deviation, got {v!r}")
    options = _estimator_options(kind, prediction, gate_probability)
    _check_noise(noise)
    if noise == "identify":
        odometry = _check_odometry(odometry, options["prediction"])
    if noise == "identify" and train_fraction <= 0:
        raise ValueError("noise='identify' needs a training window: train_fraction in (0, 1)")
    if isinstance(landmark_interval_s, bool) or not (np.isscalar(landmark_interval_s)
                                                     and np.isfinite(landmark_interval_s)
                                                     and landmark_interval_s >= 0):
        raise ValueError(f"landmark_interval_s must be a number of seconds >= 0, got {landmark_interval_s!r}")
    prep = _prepare(data, fix_robot=fix_robot, fix_interval_s=fix_interval_s, duration_s=duration_s,
                    start_s=start_s, dt=dt, landmarks=landmarks, seed=seed,
                    fix_position_m=fix_position_m, fix_heading_rad=fix_heading_rad,
                    landmark_interval_s=float(landmark_interval_s))
    source = noise if isinstance(noise, str) else ("ground-truth" if noise is None else "given")
    extra = {}
    if noise == "identify":
        if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, (int, np.integer)) \
                or max_evaluations < 5:
            raise ValueError(f"max_evaluations must be an integer >= 5, got {max_evaluations!r}")
        ident = _identify(prep, train_fraction, {**options, "gate_probability": "off"},
                          max_evaluations, functions, odometry)
        noise = {k: ident[k] for k in _NOISE_KEYS + _LANDMARK_KEYS + _MOTION_KEYS if k in ident}
        extra = {k: ident[k] for k in ("loglik", "evaluations")}
        extra["odometry"] = odometry
    elif noise is None or noise == "ground-truth":
        noise = estimate_noise(data)
    out = _filter(prep, noise, functions=functions, fix_position_m=fix_position_m,
                  fix_heading_rad=fix_heading_rad, **options)
    k0 = int(round(train_fraction * prep.steps))
    if k0 >= prep.steps:
        raise ValueError("the evaluation window is empty: lower train_fraction or lengthen the run")
    truth = prep.truth[1:, :, :2]
    e = out["x"] - truth
    e_dr = out["dr"] - truth
    nees = np.einsum("tni,tni->tn", e, np.linalg.solve(out["P"], e[..., None])[..., 0])
    ev = slice(k0, prep.steps)
    settings = {"data_set": data.name, "fix_robot": int(fix_robot), "fix_interval_s": float(fix_interval_s),
                "duration_s": float(prep.steps * dt), "dt_s": float(dt), "start_s": float(start_s),
                "landmarks": bool(landmarks), "landmark_interval_s": float(landmark_interval_s),
                "seed": int(seed), "fixes": int(prep.fix_steps.size),
                "robot_rows": int(prep.ri.size), "landmark_rows": int(prep.li.size),
                "dropped_rows": out["dropped"], "gated_rows": int(out["gated"].sum()),
                "kind": options.get("kind", "ekf"), "prediction": options.get("prediction", "euler"),
                "gate_probability": options.get("gate_probability", "off"), "noise_source": source,
                "train_fraction": float(train_fraction), "train_s": float(k0 * dt),
                "evaluation_s": [float(k0 * dt), float(prep.steps * dt)], **extra}
    used = dict(noise)
    used.update(fix_position_m=fix_position_m, fix_heading_rad=fix_heading_rad)
    return MRCLAMResult(np.sqrt((np.sum(e_dr[ev] ** 2, -1)).mean(0)),
                        np.sqrt((np.sum(e[ev] ** 2, -1)).mean(0)), nees[ev].mean(0), used,
                        settings, out["gated"])
