"""``platoon mrclam PATH [--landmarks] [--fix-robot 1] [--train-fraction 0.2] [--json] ...``.

Runs the toolkit's centralized EKF, unchanged, on an MR.CLAM data set (SPEC section 8): the
noise is identified by maximum innovation likelihood on the first ``--train-fraction`` of the
run, and the RMSE of dead reckoning and of the cooperative EKF against the ground truth and the
mean x-y NEES are reported, per robot, on the rest only.
"""
from __future__ import annotations

import argparse


def _gate(text: str):
    return text if text == "off" else float(text)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``mrclam`` parser.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``platoon`` command.
    """
    p = sub.add_parser(
        "mrclam",
        help="run the cooperative EKF on an MR.CLAM data set",
        description="Run the centralized EKF on an MR.CLAM data set (folder or .tar.xz): "
        "odometry as inputs, robot-to-robot range and bearing as the radar, one robot given "
        "absolute fixes from its ground truth plus noise. The noise is identified from the "
        "innovations of a training window (the start of the run); per-robot RMSE of dead "
        "reckoning and of the EKF, and the mean NEES, are reported on the rest.",
    )
    p.add_argument("path", help="MR.CLAM data set folder or .tar.xz archive")
    p.add_argument("--fix-robot", type=int, default=1,
                   help="robot (1-5) given absolute fixes; 0: no robot gets fixes "
                   "(default: %(default)s)")
    p.add_argument("--fix-interval", type=float, default=30.0,
                   help="interval between fixes, s (default: %(default)s)")
    p.add_argument("--landmarks", action="store_true", help="also use the landmark measurements")
    p.add_argument("--landmark-interval", type=float, default=10.0, metavar="S",
                   help="with --landmarks, the first sighting of each landmark by each robot per "
                   "S seconds only; 0: every sighting (default: %(default)s)")
    p.add_argument("--duration", type=float, default=None,
                   help="length of the run from the start, s (default: the whole data set)")
    p.add_argument("--start", type=float, default=0.0, help="offset of the start, s (default: 0)")
    p.add_argument("--dt", type=float, default=0.05, help="filter time step, s (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fix noise (default: %(default)s)")
    p.add_argument("--noise", choices=("identify", "ground-truth"), default="identify",
                   help="identify: maximum innovation likelihood on the training window (default); "
                   "ground-truth: robust estimates against the ground truth")
    p.add_argument("--train-fraction", type=float, default=0.2,
                   help="share of the run used to identify the noise, in (0, 1); the results are "
                   "reported on the rest (default: %(default)s)")
    p.add_argument("--odometry", choices=("motion", "shared", "per-robot"), default=None,
                   help="odometry noise identified: motion (q_v, q_omega growing with the speed "
                   "and the turn rate; default with the exact prediction), shared (one q_v, "
                   "q_omega; default with euler) or per-robot (one pair per robot)")
    p.add_argument("--kind", default=None,
                   help="estimator kind: ekf, oc-ekf or invariant (default: the scenarios' default)")
    p.add_argument("--prediction", default="exact", help="exact or euler (default: %(default)s)")
    p.add_argument("--gate", type=_gate, default=None, metavar="P|off",
                   help="chi-square gate probability per measurement, or off (default: 0.9999)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the command.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments of :func:`register`.

    Returns
    -------
    int
        Exit status (0).
    """
    import json

    from analysis.checks import check_seed
    from platoon.mrclam import (
        DEFAULT_GATE_PROBABILITY,
        N_ROBOTS,
        _check_odometry,
        _estimator_options,
        load_mrclam,
        run_mrclam,
    )

    check_seed(args.seed, "--seed")
    if not 0 <= args.fix_robot <= N_ROBOTS:
        raise ValueError(f"--fix-robot must be 0..{N_ROBOTS} (0: no robot gets fixes), got {args.fix_robot}")
    if not 0 <= args.train_fraction < 1 or (args.noise == "identify" and args.train_fraction == 0):
        raise ValueError(f"--train-fraction must be in (0, 1) (0 only with --noise ground-truth), "
                         f"got {args.train_fraction}")
    gate = DEFAULT_GATE_PROBABILITY if args.gate is None else args.gate
    options = _estimator_options(args.kind, args.prediction, gate)  # checked before the data are read
    if args.noise == "identify":
        _check_odometry(args.odometry, options["prediction"])
    data = load_mrclam(args.path)
    res = run_mrclam(data, fix_robot=args.fix_robot, fix_interval_s=args.fix_interval,
                     duration_s=args.duration, start_s=args.start, dt=args.dt,
                     landmarks=args.landmarks, seed=args.seed, noise=args.noise,
                     train_fraction=args.train_fraction, kind=args.kind,
                     prediction=args.prediction, gate_probability=gate,
                     landmark_interval_s=args.landmark_interval, odometry=args.odometry)
    if args.json:
        print(json.dumps(res.to_dict()))
        return 0
    s = res.settings
    fixes = (f"robot {s['fix_robot']} fixed every {s['fix_interval_s']:g} s ({s['fixes']} fixes)"
             if s["fix_robot"] else "no robot fixed (the filter starts at the ground truth)")
    print(f"MR.CLAM {s['data_set']}: {s['duration_s']:.0f} s, {fixes}, landmarks "
          f"{'on' if s['landmarks'] else 'off'}, {s['robot_rows']} robot-to-robot rows, "
          f"{s['gated_rows']} gated, {s['dropped_rows']} dropped; estimator {s['kind']}, "
          f"{s['prediction']} prediction, gate {s['gate_probability']}")
    nz = res.noise
    how = {"identify": f"identified on the first {s['train_s']:.0f} s",
           "ground-truth": "estimated against the ground truth"}.get(s["noise_source"], s["noise_source"])
    lm = (f"; landmarks: range {nz['landmark_range_m']:.3g} m, bearing {nz['landmark_bearing_rad']:.3g} rad"
          if "landmark_range_m" in nz else "")

    def g(v):
        return ", ".join(f"{x:.3g}" for x in v) if isinstance(v, list) else f"{v:.3g}"

    if "q_v_per_v2" in nz:
        lm += (f"; plus {nz['q_v_per_v2']:.3g} s * v^2 to q_v, {nz['q_omega_per_omega2']:.3g} s * "
               f"omega^2 + {nz['q_omega_per_v2']:.3g} s * v^2 to q_omega")
    print(f"noise ({how}): q_v {g(nz['q_v'])} m^2/s, q_omega {g(nz['q_omega'])} rad^2/s, "
          f"range {nz['range_m']:.3g} m, bearing {nz['bearing_rad']:.3g} rad{lm}")
    lo, hi = s["evaluation_s"]
    print(f"errors from {lo:.0f} s to {hi:.0f} s:")
    print(res.table())
    return 0
