"""``platoon mrclam PATH [--fix-robot 1] [--fix-interval 30] [--landmarks] [--json]``.

Runs the toolkit's centralized EKF, unchanged, on an MR.CLAM data set (SPEC section 8) and
prints, per robot, the RMSE of dead reckoning and of the cooperative EKF against the ground
truth, and the mean x-y NEES.
"""
from __future__ import annotations


def register(sub):
    p = sub.add_parser(
        "mrclam",
        help="run the cooperative EKF on an MR.CLAM data set",
        description="Run the centralized EKF on an MR.CLAM data set (folder or .tar.xz): "
        "odometry as inputs, robot-to-robot range and bearing as the radar, one robot given "
        "absolute fixes from its ground truth plus noise. Prints per-robot RMSE of dead "
        "reckoning and of the EKF, and the mean NEES.",
    )
    p.add_argument("path", help="MR.CLAM data set folder or .tar.xz archive")
    p.add_argument("--fix-robot", type=int, default=1,
                   help="robot (1-5) given absolute fixes, 0 for none (default: %(default)s)")
    p.add_argument("--fix-interval", type=float, default=30.0,
                   help="interval between fixes, s (default: %(default)s)")
    p.add_argument("--landmarks", action="store_true", help="also use the landmark measurements")
    p.add_argument("--duration", type=float, default=None,
                   help="length of the run from the start, s (default: the whole data set)")
    p.add_argument("--start", type=float, default=0.0, help="offset of the start, s (default: 0)")
    p.add_argument("--dt", type=float, default=0.02, help="filter time step, s (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fix noise (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from platoon.mrclam import load_mrclam, run_mrclam

    if not 0 <= args.fix_robot <= 5:
        raise ValueError(f"--fix-robot must be 0..5, got {args.fix_robot}")
    data = load_mrclam(args.path)
    res = run_mrclam(data, fix_robot=args.fix_robot, fix_interval_s=args.fix_interval,
                     duration_s=args.duration, start_s=args.start, dt=args.dt,
                     landmarks=args.landmarks, seed=args.seed)
    if args.json:
        print(json.dumps(res.to_dict()))
        return 0
    s = res.settings
    print(f"MR.CLAM {s['data_set']}: {s['duration_s']:.0f} s, robot {s['fix_robot']} fixed every "
          f"{s['fix_interval_s']:g} s, landmarks {'on' if s['landmarks'] else 'off'}, "
          f"{s['robot_rows']} robot-to-robot rows, {s['dropped_rows']} dropped")
    nz = res.noise
    print(f"noise (estimated vs ground truth): q_v {nz['q_v']:.3g} m^2/s, q_omega "
          f"{nz['q_omega']:.3g} rad^2/s, range {nz['range_m']:.3g} m, bearing "
          f"{nz['bearing_rad']:.3g} rad")
    print(res.table())
    return 0
