"""``platoon analyze``: stability analysis of the relative-frame model (paper Sec. 3.2, 4.1).

Subcommands
-----------
``platoon analyze equilibrium [params] [--json]``
    The nominal equilibrium (Eq. 16) and the eigenvalues of its linearization (Eq. 17-19):
    state in deg, deg, m, eigenvalues, verdict (stable, marginal or unstable:
    :func:`analysis.relative.classify_abscissa`). ``--json`` prints one JSON object with keys
    ``state`` (SI: rad, rad, m), ``state_deg``, ``eigenvalues`` ([re, im] pairs, 1/s),
    ``stable``, ``verdict``, ``spectral_abscissa`` (1/s), ``residual``, ``branch``, ``params`` (SI, plus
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

``platoon analyze string [params] [--channel lateral|spacing] [--json] [--out DIR]``
    String stability of the chain: ``||G||_inf`` of the predecessor -> follower transfer, the
    peak frequency, the verdict and the straight-flight condition ``K_A - K_T >= 2`` (SymPy).
    ``--json``: ``hinf``, ``string_stable``, ``peak_frequency_rad_s``, ``channel``,
    ``pair_stable``, ``condition``, ``boundary_value``, ``params``. ``--out``: ``string_bode.png``,
    ``string_stability_map.nc``/``.png`` (gains), and unless ``--no-time-domain``
    ``string_amplification.png`` (the ``string`` scenario for two gain pairs).
``platoon analyze robustness [params] [--gain-sigma S] [--v-sigma S] [--samples N] [--seed N]
[--criterion stability|string_stability] [--json] [--out DIR]``
    Probability of instability with normal gains ``N(K, S K)`` (and a normal speed), its 95 %
    Clopper-Pearson interval; ``--out``: ``robustness_map.nc``/``.png`` over the nominal gains.
``platoon analyze margins [params] [--delay-s D] [--json] [--out DIR]``
    Gain and phase margins of the pair loop broken at the turn-rate command, the exact delay
    margin and its Pade check; ``--out``: ``delay_margin_map.nc``/``.png`` over the gains.

Parameters common to all (defaults: the paper's Fig. 11): ``--v 30`` (m/s), ``--r-d 50`` (m),
``--omega-deg 3`` (deg/s), ``--k-target 2``, ``--k-attacker 4``, ``--lateral sine``
(or ``small_angle``), ``--velocity downstream`` (or ``upstream``). Accepted ranges
(:data:`analysis.relative.PARAMETER_RANGES`): ``v`` and ``r_d`` 1e-6 to 1e6 (m/s, m), ``omega``
and the gains -1e6 to 1e6 (rad/s, -); anything else is one line on stderr and exit status 2.
"""
from __future__ import annotations

import math

LATERAL = ("sine", "small_angle")
VELOCITY = ("downstream", "upstream")
GRID_NAMES = ("k_target", "k_attacker", "v", "r_d", "omega")


def register(sub) -> None:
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
    _register_beyond(s)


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


def _check(key, value, option):
    """One physical parameter through the shared validation of :mod:`analysis.relative`.

    ``omega`` arrives in deg/s on the command line and is checked in rad/s (the range is
    stated in rad/s in the message).
    """
    from analysis.checks import check_parameter

    label = option if key != "omega" else f"{option} (as rad/s)"
    return check_parameter(key, math.radians(value) if key == "omega" else value, label=label)


def _validate_params(args) -> dict:
    if args.lateral not in LATERAL:
        raise ValueError(f"--lateral must be one of {', '.join(LATERAL)}, got {args.lateral!r}")
    if args.velocity not in VELOCITY:
        raise ValueError(f"--velocity must be one of {', '.join(VELOCITY)}, got {args.velocity!r}")
    return {
        "v": _check("v", args.v, "--v"),
        "r_d": _check("r_d", args.r_d, "--r-d"),
        "omega": _check("omega", args.omega_deg, "--omega-deg"),
        "k_target": _check("k_target", args.k_target, "--k-target"),
        "k_attacker": _check("k_attacker", args.k_attacker, "--k-attacker"),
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
        "verdict": eq.verdict,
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
    print(f"spectral abscissa {rec['spectral_abscissa']:+.6f} 1/s: {rec['verdict']}")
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
        for end, val in (("LO", lo), ("HI", hi)):
            _check(key, val, f"--{axis}-range {end} ({key})")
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
    from analysis.stability import stability_map, stability_verdict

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
    verdict = stability_verdict(da).values
    print(f"wrote {nc}")
    print(f"wrote {png}")
    print(f"{verdict.size} points: {int((verdict == 'stable').sum())} stable, "
          f"{int((verdict == 'marginal').sum())} marginal, {int((verdict == 'unstable').sum())} unstable, "
          f"{int((verdict == '').sum())} without equilibrium")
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


# ---------------------------------------------------------------------------------------------
# Beyond the pair: string stability, stochastic robustness, margins
# ---------------------------------------------------------------------------------------------

CHANNELS = ("lateral", "spacing")
CRITERIA = ("stability", "string_stability")
#: Reference gains drawn beside the user's in the Bode plot: inside and outside K_A - K_T >= 2.
_BODE_REFERENCES = ((1.0, 4.0), (4.0, 4.0))


def _register_beyond(s):
    st = s.add_parser("string", help="string stability of the chain (JSON, netCDF + PNG)",
                      description="Peak predecessor-to-follower gain ||G||_inf of the chain, its "
                      "frequency and the verdict (string stable when ||G||_inf <= 1), with the "
                      "straight-flight condition derived by SymPy.")
    _add_params(st)
    st.add_argument("--channel", default="lateral", help="lateral (turn rate, cross-track) or spacing "
                    "(speed) (default %(default)s)")
    st.add_argument("--n", type=int, default=60, help="map points per gain axis (default %(default)s)")
    st.add_argument("--no-time-domain", action="store_true",
                    help="with --out: skip the two 90 s runs of the 'string' scenario")
    st.add_argument("--json", action="store_true", help="print one JSON object (SI units)")
    st.add_argument("--out", default=None, help="folder for netCDF and PNG (default: none)")
    st.set_defaults(func=run_string)

    rb = s.add_parser("robustness", help="probability of instability under random gains (JSON, netCDF + PNG)",
                      description="Stochastic robustness: the gains drawn from normal distributions "
                      "N(K, sigma K) (and the speed from N(v, sigma v)), the probability that the pair "
                      "is unstable (or not string stable) with its 95 % Clopper-Pearson interval.")
    _add_params(rb)
    rb.add_argument("--gain-sigma", type=float, default=0.2,
                    help="relative standard deviation of both gains (default %(default)s)")
    rb.add_argument("--v-sigma", type=float, default=0.0,
                    help="relative standard deviation of the speed, truncated at 0 (default %(default)s)")
    rb.add_argument("--samples", type=int, default=100000, help="Monte Carlo samples (default %(default)s)")
    rb.add_argument("--seed", type=int, default=0, help="seed (default %(default)s)")
    rb.add_argument("--criterion", default="stability", help="stability or string_stability (default %(default)s)")
    rb.add_argument("--n", type=int, default=25, help="map points per gain axis (default %(default)s)")
    rb.add_argument("--map-samples", type=int, default=2000, help="samples per map point (default %(default)s)")
    rb.add_argument("--json", action="store_true", help="print one JSON object")
    rb.add_argument("--out", default=None, help="folder for netCDF and PNG (default: none)")
    rb.set_defaults(func=run_robustness)

    mg = s.add_parser("margins", help="gain, phase and delay margins of the pair loop (JSON, netCDF + PNG)",
                      description="Margins of the pair loop broken at the follower's turn-rate command "
                      "(python-control), the exact delay margin and its check with a Pade model.")
    _add_params(mg)
    mg.add_argument("--delay-s", type=float, default=0.0, help="delay already in the loop, s (default %(default)s)")
    mg.add_argument("--n", type=int, default=60, help="map points per gain axis (default %(default)s)")
    mg.add_argument("--json", action="store_true", help="print one JSON object")
    mg.add_argument("--out", default=None, help="folder for netCDF and PNG (default: none)")
    mg.set_defaults(func=run_margins)


def _check_count(name, value, low, high):
    if not low <= value <= high:
        raise ValueError(f"{name} must be an integer from {low} to {high}, got {value!r}")


def _out_dir(args):
    if args.out is None:
        return None
    from analysis.files import check_output_dir

    return check_output_dir(args.out)


def _save(da, out, stem):
    """Write ``da`` as ``out/stem.nc`` (atomically) with netCDF-safe attributes."""
    import numpy as np

    from analysis.files import atomic_path

    saved = da.copy()
    saved.attrs = {k: (v if isinstance(v, (str, int, float, np.integer, np.floating)) and not isinstance(v, bool)
                       else str(v)) for k, v in da.attrs.items()}
    for name in list(saved.coords):
        if saved.coords[name].dtype == bool:
            saved.coords[name] = saved.coords[name].astype("int8")
    nc = out / f"{stem}.nc"
    with atomic_path(nc) as tmp:
        saved.to_netcdf(tmp)
    return nc


def _savefig(art, path):
    import matplotlib.pyplot as plt

    from analysis.files import save_figure_atomic

    save_figure_atomic(art.figure, path, dpi=120, format="png")
    plt.close(art.figure)
    return path


def _gain_grid(n):
    import numpy as np

    return {"k_target": np.linspace(0.1, 10.0, n), "k_attacker": np.linspace(0.1, 10.0, n)}


def run_string(args) -> int:
    params = _validate_params(args)
    if args.channel not in CHANNELS:
        raise ValueError(f"--channel must be one of {', '.join(CHANNELS)}, got {args.channel!r}")
    _check_count("--n", args.n, 2, 2000)
    out = _out_dir(args)
    import json

    from analysis.strings import string_stability, string_stability_condition

    model = _model(args)
    ss = string_stability(model, v=params["v"], r_d=params["r_d"], omega=params["omega"], channel=args.channel)
    cond = string_stability_condition(args.lateral, args.velocity)
    margin = cond.margin(params["k_target"], params["k_attacker"])
    rec = _jsonable({**{k: v for k, v in ss.to_dict().items() if k not in ("numerator", "denominator")},
                     "condition": f"{cond.condition} (straight flight, lateral, where the pair is stable)",
                     "boundary_value": margin,
                     "numerator": ss.to_dict()["numerator"], "denominator": ss.to_dict()["denominator"],
                     "params": {**params, "omega_deg": float(args.omega_deg)}})
    written = []
    if out is not None:
        written = _string_outputs(args, params, model, ss, out)
    if args.json:
        print(json.dumps(rec))
    else:
        side = ("on the boundary of" if abs(margin) < 1e-12 else
                ("inside" if margin > 0 else "outside"))
        print(f"model: lateral={args.lateral}, velocity={args.velocity}, K_T={args.k_target:g}, K_A={args.k_attacker:g}")
        print(f"parameters: v={params['v']:g} m/s, r_d={params['r_d']:g} m, omega={args.omega_deg:g} deg/s, "
              f"channel={args.channel}")
        print(f"||G||_inf = {ss.hinf:.6f} at {ss.peak_frequency:.4g} rad/s: "
              f"{'string stable' if ss.string_stable else 'NOT string stable'}"
              f"{'' if ss.pair_stable else ' (the pair itself is unstable)'}")
        print(f"straight-flight condition (SymPy): {cond.condition}; K_A - K_T - 2 = {margin:+.4g}: "
              f"{side} the string-stable region")
        for path in written:
            print(f"wrote {path}")
    return 0


def _string_outputs(args, params, model, ss, out):
    from analysis.plotting import (
        plot_string_amplification,
        plot_string_bode,
        plot_string_stability_map,
    )
    from analysis.relative import RelativeModel
    from analysis.strings import string_stability, string_stability_map

    written = []
    refs = [string_stability(RelativeModel(kt, ka, args.lateral, args.velocity), v=params["v"], r_d=params["r_d"],
                             omega=params["omega"], channel=args.channel, frequencies=ss.frequency)
            for kt, ka in _BODE_REFERENCES if (kt, ka) != (params["k_target"], params["k_attacker"])]
    written.append(_savefig(plot_string_bode([ss] + refs), out / "string_bode.png"))
    da = string_stability_map(model, _gain_grid(args.n), channel=args.channel, v=params["v"], r_d=params["r_d"],
                              omega=params["omega"])
    written.append(_save(da, out, "string_stability_map"))
    written.append(_savefig(plot_string_stability_map(da), out / "string_stability_map.png"))
    if not args.no_time_domain:
        from platoon.chain_response import measure_string_amplification

        runs = [measure_string_amplification(k_target=kt, k_attacker=ka) for kt, ka in ((2.0, 4.0), (4.0, 4.0))]
        art = plot_string_amplification([r.peaks for r in runs], [r.predicted for r in runs],
                                        labels=[f"K_T={r.k_target:g}, K_A={r.k_attacker:g}" for r in runs])
        written.append(_savefig(art, out / "string_amplification.png"))
    return written


def run_robustness(args) -> int:
    params = _validate_params(args)
    _finite("--gain-sigma", args.gain_sigma, "", positive=False)
    _finite("--v-sigma", args.v_sigma, "", positive=False)
    if args.gain_sigma < 0 or args.v_sigma < 0:
        raise ValueError(f"--gain-sigma and --v-sigma must be >= 0, got {args.gain_sigma!r} and {args.v_sigma!r}")
    _check_count("--samples", args.samples, 1, 10**8)
    _check_count("--map-samples", args.map_samples, 1, 10**6)
    _check_count("--n", args.n, 2, 200)
    if args.seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {args.seed!r}")
    if args.criterion not in CRITERIA:
        raise ValueError(f"--criterion must be one of {', '.join(CRITERIA)}, got {args.criterion!r}")
    out = _out_dir(args)
    import json

    from scipy import stats

    from analysis.robustness import probability_of_instability, robustness_map

    model = _model(args)
    dist = {}
    for k in ("k_target", "k_attacker"):
        dist[k] = stats.norm(params[k], args.gain_sigma * abs(params[k])) if args.gain_sigma > 0 else None
    dist = {k: d for k, d in dist.items() if d is not None}
    v_dist = {}
    if args.v_sigma > 0:
        sd = args.v_sigma * params["v"]
        v_dist["v"] = stats.truncnorm(-params["v"] / sd, math.inf, loc=params["v"], scale=sd)
    fixed = {k: params[k] for k in ("v", "r_d", "omega") if k not in v_dist}
    if not dist and not v_dist:
        raise ValueError("nothing is random: give --gain-sigma > 0 or --v-sigma > 0")
    res = probability_of_instability(model, distributions={**dist, **v_dist}, samples=args.samples, seed=args.seed,
                                     criterion=args.criterion, **fixed,
                                     **{k: params[k] for k in ("k_target", "k_attacker") if k not in dist})
    written = []
    if out is not None:
        from analysis.plotting import plot_robustness_map

        da = robustness_map(model, _gain_grid(args.n), gain_sigma=args.gain_sigma, distributions=v_dist or None,
                            samples=args.map_samples, seed=args.seed, criterion=args.criterion, **fixed)
        written = [_save(da, out, "robustness_map"), _savefig(plot_robustness_map(da), out / "robustness_map.png")]
    rec = _jsonable({**res.to_dict(), "gain_sigma": args.gain_sigma, "v_sigma": args.v_sigma,
                     "params": {**params, "omega_deg": float(args.omega_deg)}})
    if args.json:
        print(json.dumps(rec))
        return 0
    lo, hi = res.interval
    print(f"model: lateral={args.lateral}, velocity={args.velocity}, nominal K_T={args.k_target:g}, "
          f"K_A={args.k_attacker:g}; gains N(K, {args.gain_sigma:g} K), speed sigma {args.v_sigma:g} v")
    print(f"parameters: v={params['v']:g} m/s, r_d={params['r_d']:g} m, omega={args.omega_deg:g} deg/s")
    print(f"P(not {args.criterion.replace('_', ' ')}) = {res.probability:.5f} "
          f"(95 % Clopper-Pearson {lo:.5f} .. {hi:.5f}; {int(res.unstable.sum())} of {res.n_samples} samples, "
          f"seed {res.seed})")
    for path in written:
        print(f"wrote {path}")
    return 0


def run_margins(args) -> int:
    params = _validate_params(args)
    _finite("--delay-s", args.delay_s, "s")
    if args.delay_s < 0:
        raise ValueError(f"--delay-s must be >= 0 s, got {args.delay_s!r}")
    _check_count("--n", args.n, 2, 2000)
    out = _out_dir(args)
    import json

    from analysis.loop_margins import delay_margin_map, margins

    model = _model(args)
    m = margins(model, v=params["v"], r_d=params["r_d"], omega=params["omega"], delay_s=args.delay_s)
    written = []
    if out is not None:
        from analysis.plotting import plot_delay_margin_map

        da = delay_margin_map(model, _gain_grid(args.n), v=params["v"], r_d=params["r_d"], omega=params["omega"])
        written = [_save(da, out, "delay_margin_map"), _savefig(plot_delay_margin_map(da), out / "delay_margin_map.png")]
    rec = _jsonable({**m.to_dict(), "params": {**params, "omega_deg": float(args.omega_deg)}})
    if args.json:
        print(json.dumps(rec))
        return 0
    gm = "inf" if not math.isfinite(m.gain_margin) else f"{m.gain_margin:.4g} ({20 * math.log10(m.gain_margin):.2f} dB)"
    print(f"model: lateral={args.lateral}, velocity={args.velocity}, K_T={args.k_target:g}, K_A={args.k_attacker:g}")
    print(f"parameters: v={params['v']:g} m/s, r_d={params['r_d']:g} m, omega={args.omega_deg:g} deg/s, "
          f"delay {args.delay_s:g} s")
    if m.gain_reduction_margin > 0:
        gm += f" (gain reduction margin {m.gain_reduction_margin:.3g})"
    print(f"gain margin {gm}, phase margin {m.phase_margin_deg:.3f} deg at {m.crossover_frequency:.4g} rad/s")
    print(f"delay margin {m.delay_margin_s:.6f} s (exact), {m.delay_margin_pade_s:.6f} s (Pade order 10): "
          f"{'stable' if m.stable else 'unstable'}")
    for path in written:
        print(f"wrote {path}")
    return 0
