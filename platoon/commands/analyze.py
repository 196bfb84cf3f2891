"""``platoon analyze``: stability analysis of the relative-frame model (paper Sec. 3.2, 4.1).

Subcommands
-----------
``platoon analyze equilibrium [params] [--json]``
    The nominal equilibrium (Eq. 16) and the eigenvalues of its linearization (Eq. 17-19):
    state in deg, deg, m, eigenvalues, verdict. ``--json`` prints one JSON object with keys
    ``state`` (SI: rad, rad, m), ``state_deg``, ``eigenvalues`` ([re, im] pairs, 1/s),
    ``stable``, ``spectral_abscissa`` (1/s), ``residual``, ``branch``, ``params`` (SI, plus
    ``omega_deg``) and ``model``.
``platoon analyze map --x NAME --x-range LO HI [--nx N] --y NAME --y-range LO HI [--ny N]
[params] [--out DIR]``
    Spectral abscissa of the nominal equilibrium on a grid of two parameters, written as
    ``DIR/stability_map_<x>_<y>.nc`` (netCDF, SI units: omega in rad/s) and ``.png``. NAME is
    one of ``k_target``, ``k_attacker``, ``v`` (m/s), ``r_d`` (m), ``omega_deg`` or
    ``omega`` (both given in deg/s on the command line). The ranges are inclusive.
``platoon analyze portrait [params] [--out FILE_OR_DIR] [--kind both|3d|slices]``
    Phase portrait (Fig. 11): six trajectories, the equilibrium, the vector field; a PNG
    (``FILE_OR_DIR`` ending in ``.png``, else ``DIR/phase_portrait.png``).

Parameters common to all (defaults: the paper's Fig. 11): ``--v 30`` (m/s), ``--r-d 50`` (m),
``--omega-deg 3`` (deg/s), ``--k-target 2``, ``--k-attacker 4``, ``--lateral sine``
(or ``small_angle``), ``--velocity downstream`` (or ``upstream``).
"""
from __future__ import annotations

import math

LATERAL = ("sine", "small_angle")
VELOCITY = ("downstream", "upstream")
GRID_NAMES = ("k_target", "k_attacker", "v", "r_d", "omega")


def register(sub):
    p = sub.add_parser(
        "analyze",
        help="equilibrium, eigenvalues, stability maps and phase portraits of the guidance law",
        description="Stability analysis of the relative-frame model of two consecutive agents "
        "(paper Eq. 14-19): the equilibrium and its eigenvalues, gain/parameter stability maps "
        "(netCDF + PNG), and phase portraits (PNG). Angles are given and shown in degrees, "
        "computed in radians.",
    )
    s = p.add_subparsers(dest="analyze_command", metavar="WHAT")
    s.required = True

    eq = s.add_parser("equilibrium", help="equilibrium state, eigenvalues and verdict",
                      description="The nominal equilibrium (Eq. 16) and the eigenvalues of the "
                      "linearization there (Eq. 17-19).")
    _add_params(eq)
    eq.add_argument("--json", action="store_true",
                    help="print one JSON object (SI units) instead of text")
    eq.set_defaults(func=run_equilibrium)

    mp = s.add_parser("map", help="stability map over two parameters (netCDF + PNG)",
                      description="Spectral abscissa of the nominal equilibrium on a grid of two "
                      f"parameters among {', '.join(GRID_NAMES)} (omega in deg/s on the command "
                      "line, rad/s in the file). NaN where no equilibrium exists.")
    _add_params(mp)
    mp.add_argument("--x", default="k_target", help="horizontal parameter (default %(default)s)")
    mp.add_argument("--x-range", nargs=2, type=float, default=(0.1, 10.0), metavar=("LO", "HI"),
                    help="inclusive range of --x (default 0.1 10)")
    mp.add_argument("--nx", type=int, default=60, help="grid points along x (default %(default)s)")
    mp.add_argument("--y", default="k_attacker", help="vertical parameter (default %(default)s)")
    mp.add_argument("--y-range", nargs=2, type=float, default=(0.1, 10.0), metavar=("LO", "HI"),
                    help="inclusive range of --y (default 0.1 10)")
    mp.add_argument("--ny", type=int, default=60, help="grid points along y (default %(default)s)")
    mp.add_argument("--out", default="results/analyze", help="output folder (default %(default)s)")
    mp.set_defaults(func=run_map)

    pp = s.add_parser("portrait", help="phase portrait (PNG)",
                      description="Phase portrait of the relative-frame model (Fig. 11): six "
                      "trajectories from spread initial states, the equilibrium, the vector field.")
    _add_params(pp)
    pp.add_argument("--out", default="results/analyze",
                    help="PNG file (ending in .png) or folder (default %(default)s)")
    pp.add_argument("--kind", default="both", help="both, 3d or slices (default %(default)s)")
    pp.add_argument("--t-final", type=float, default=60.0,
                    help="integration time, s (default %(default)s)")
    pp.set_defaults(func=run_portrait)


def _add_params(p):
    p.add_argument("--v", type=float, default=30.0, help="speed, m/s (default %(default)s)")
    p.add_argument("--r-d", type=float, default=50.0,
                   help="desired separation, m (default %(default)s)")
    p.add_argument("--omega-deg", type=float, default=3.0,
                   help="turn rate of the predecessor, deg/s (default %(default)s)")
    p.add_argument("--k-target", type=float, default=2.0, help="gain K_T (default %(default)s)")
    p.add_argument("--k-attacker", type=float, default=4.0, help="gain K_A (default %(default)s)")
    p.add_argument("--lateral", default="sine",
                   help=f"lateral law: {' or '.join(LATERAL)} (default %(default)s)")
    p.add_argument("--velocity", default="downstream",
                   help=f"velocity law: {' or '.join(VELOCITY)} (default %(default)s)")


# ---------------------------------------------------------------------------------------------
# Validation (raises ValueError before any work)
# ---------------------------------------------------------------------------------------------


def _finite(name, value, unit, positive=False):
    if not math.isfinite(value) or (positive and value <= 0):
        need = "a finite number > 0" if positive else "a finite number"
        raise ValueError(f"{name} must be {need}{' ' + unit if unit else ''}, got {value!r}")


def _validate_params(args) -> dict:
    if args.lateral not in LATERAL:
        raise ValueError(f"--lateral must be one of {', '.join(LATERAL)}, got {args.lateral!r}")
    if args.velocity not in VELOCITY:
        raise ValueError(f"--velocity must be one of {', '.join(VELOCITY)}, got {args.velocity!r}")
    _finite("--v", args.v, "m/s", positive=True)
    _finite("--r-d", args.r_d, "m", positive=True)
    _finite("--omega-deg", args.omega_deg, "deg/s")
    _finite("--k-target", args.k_target, "")
    _finite("--k-attacker", args.k_attacker, "")
    return {
        "v": float(args.v),
        "r_d": float(args.r_d),
        "omega": math.radians(args.omega_deg),
        "k_target": float(args.k_target),
        "k_attacker": float(args.k_attacker),
    }


def _model(args):
    from analysis.relative import RelativeModel

    return RelativeModel(k_target=args.k_target, k_attacker=args.k_attacker,
                         lateral=args.lateral, velocity=args.velocity)


def _jsonable(obj):
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (complex, np.complexfloating)):
        return [float(obj.real), float(obj.imag)]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if obj is None or isinstance(obj, (str, int)):
        return obj
    return str(obj)


def equilibrium_record(eq, args, params) -> dict:
    """The JSON object of ``platoon analyze equilibrium --json`` (SI units)."""
    import numpy as np

    state = np.asarray(eq.state, dtype=float)
    ev = np.asarray(eq.eigenvalues, dtype=complex)
    return _jsonable({
        "state": state.tolist(),
        "state_deg": [math.degrees(state[0]), math.degrees(state[1]), float(state[2])],
        "state_names": ["lambda_prev (rad)", "lambda_k (rad)", "rho (m)"],
        "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
        "stable": bool(eq.stable),
        "spectral_abscissa": float(eq.spectral_abscissa),
        "residual": float(np.max(np.abs(eq.residual))),
        "branch": getattr(eq, "branch", None),
        "params": {**params, "omega_deg": float(args.omega_deg)},
        "model": {"lateral": args.lateral, "velocity": args.velocity},
    })


def run_equilibrium(args) -> int:
    params = _validate_params(args)
    import json

    model = _model(args)
    eq = model.equilibrium(v=params["v"], r_d=params["r_d"], omega=params["omega"])
    rec = equilibrium_record(eq, args, params)
    if args.json:
        print(json.dumps(rec))
        return 0
    s = rec["state_deg"]
    print(f"model: lateral={args.lateral}, velocity={args.velocity}, K_T={args.k_target:g}, "
          f"K_A={args.k_attacker:g}")
    print(f"parameters: v={params['v']:g} m/s, r_d={params['r_d']:g} m, "
          f"omega={args.omega_deg:g} deg/s")
    print(f"equilibrium [lambda_prev, lambda_k, rho] = [{s[0]:.4f} deg, {s[1]:.4f} deg, "
          f"{s[2]:.4f} m] (residual {rec['residual']:.1e})")
    print("eigenvalues (1/s):")
    for re, im in rec["eigenvalues"]:
        print(f"  {re:+.6f} {'+' if im >= 0 else '-'} {abs(im):.6f}j")
    verdict = "stable" if rec["stable"] else "unstable"
    print(f"spectral abscissa {rec['spectral_abscissa']:+.6f} 1/s: {verdict}")
    return 0


def _validate_grid(args, params):
    names = {}
    for axis in ("x", "y"):
        name = getattr(args, axis)
        key = "omega" if name == "omega_deg" else name
        if key not in GRID_NAMES:
            raise ValueError(
                f"--{axis} must be a parameter among {', '.join(GRID_NAMES)} (or omega_deg), "
                f"got {name!r}"
            )
        names[axis] = key
    if names["x"] == names["y"]:
        raise ValueError(f"--x and --y must be different parameters, got {names['x']!r} twice")
    grids = {}
    for axis in ("x", "y"):
        lo, hi = getattr(args, f"{axis}_range")
        n = getattr(args, f"n{axis}")
        key = names[axis]
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
            raise ValueError(f"--{axis}-range must be two finite numbers LO < HI, got {lo!r} {hi!r}")
        if key in ("v", "r_d") and lo <= 0:
            unit = "m/s" if key == "v" else "m"
            raise ValueError(f"--{axis}-range for {key} must be > 0 {unit}, got LO={lo!r}")
        if n < 2 or n > 2000:
            raise ValueError(f"--n{axis} must be an integer from 2 to 2000, got {n!r}")
        grids[key] = (lo, hi, n)
    return names, grids


def run_map(args) -> int:
    params = _validate_params(args)
    names, grids = _validate_grid(args, params)
    import matplotlib.pyplot as plt
    import numpy as np

    from analysis.files import atomic_path, check_output_dir
    from analysis.plotting import plot_stability_map
    from analysis.stability import stability_map

    grid = {}
    for axis in ("x", "y"):
        key = names[axis]
        lo, hi, n = grids[key]
        values = np.linspace(lo, hi, n)
        grid[key] = np.radians(values) if key == "omega" else values
    fixed = {k: params[k] for k in ("v", "r_d", "omega") if k not in grid}
    out = check_output_dir(args.out)  # before computing; files of other maps are left alone
    model = _model(args)
    da = stability_map(model, grid=grid, **fixed)
    stem = f"stability_map_{names['x']}_{names['y']}"
    ds_attrs = {}
    for k, v in da.attrs.items():
        ds_attrs[k] = v if isinstance(v, (str, int, float, np.integer, np.floating)) and not isinstance(v, bool) else str(v)
    ds_attrs.update({
        "lateral": args.lateral, "velocity": args.velocity,
        "k_target": params["k_target"], "k_attacker": params["k_attacker"],
        "v_m_per_s": params["v"], "r_d_m": params["r_d"], "omega_rad_per_s": params["omega"],
        "units": "1/s", "grid_note": "coordinates in SI units (omega in rad/s)",
    })
    saved = da.copy()
    saved.attrs = ds_attrs
    nc = out / f"{stem}.nc"
    with atomic_path(nc) as tmp:
        saved.to_netcdf(tmp)
    art = plot_stability_map(da)
    png = out / f"{stem}.png"
    with atomic_path(png) as tmp:
        art.figure.savefig(tmp, dpi=120)
    plt.close(art.figure)
    values = np.asarray(da.values, dtype=float)
    finite = np.isfinite(values)
    print(f"wrote {nc}")
    print(f"wrote {png}")
    print(f"{values.size} points: {int((finite & (values < 0)).sum())} stable, "
          f"{int((finite & (values >= 0)).sum())} unstable, {int((~finite).sum())} without equilibrium")
    return 0


def run_portrait(args) -> int:
    params = _validate_params(args)
    if args.kind not in ("both", "3d", "slices"):
        raise ValueError(f"--kind must be one of both, 3d, slices, got {args.kind!r}")
    _finite("--t-final", args.t_final, "s", positive=True)
    from pathlib import Path

    import matplotlib.pyplot as plt

    from analysis.files import atomic_path, check_output_dir
    from analysis.plotting import plot_phase_portrait
    from analysis.portrait import find_phase_portrait

    model = _model(args)
    # The equilibrium is looked up first: no equilibrium is a user error, reported before
    # integrating anything.
    model.equilibrium(v=params["v"], r_d=params["r_d"], omega=params["omega"])
    if Path(args.out).suffix.lower() == ".png":  # checked before computing
        png = check_output_dir(args.out, kind="file")
    else:
        png = check_output_dir(args.out) / "phase_portrait.png"
    portrait = find_phase_portrait(model, v=params["v"], r_d=params["r_d"],
                                   omega=params["omega"], t_final=args.t_final)
    png.parent.mkdir(parents=True, exist_ok=True)
    art = plot_phase_portrait(portrait, kind=args.kind)
    with atomic_path(png) as tmp:
        art.figure.savefig(tmp, dpi=120)
    plt.close(art.figure)
    print(f"wrote {png}")
    n_conv = sum(tr.converged for tr in portrait.trajectories)
    print(f"{n_conv} of {len(portrait.trajectories)} trajectories converged to the equilibrium; "
          "final distances " + ", ".join(f"{d:.1e}" for d in portrait.final_distances))
    return 0
