"""Stability section of ``platoon reproduce``: paper Sec. 3.2 (Eq. 16-19) and Sec. 4.1 (Fig. 11).

Rows of the claims table (SPEC section 6):

* ``Sec. 3.2, Eq. 19``: every eigenvalue has a negative real part at ``v_d = 30 m/s``,
  ``r_d = 50 m``, ``lambda_eq = 15 deg`` (the paper's roots of Eq. 19 beside the eigenvalues of
  the toolkit's own Jacobian at its own equilibrium for the turn rate this ``lambda_eq`` implies).
* ``Sec. 4.1, Fig. 11``: at ``omega_d = 3 deg/s`` six trajectories converge to
  ``[2.50 deg, -2.50 deg, 50.0 m]``.
* ``Sec. 3.2, Eq. 17`` / ``Eq. 18`` / ``Eq. 19 (polynomial)``: the printed expressions against the
  toolkit's symbolic derivation (:func:`analysis.paper.check_paper_equations`), with where they hold.
* ``Sec. 3.2, Eq. 16``: the symmetric equilibrium exists only when ``K_A - K_T = 2`` (sine law),
  checked numerically on a gain map.

Figures: ``fig11_phase_portrait.png``, ``stability_map_gains.png``, ``eigenvalues.png``.
"""
from __future__ import annotations

import math
from os import PathLike
from pathlib import Path

from analysis.files import save_figure_atomic
from platoon.reproduce import Claim

V_D, R_D, LAMBDA_EQ_DEG, OMEGA_FIG11_DEG = 30.0, 50.0, 15.0, 3.0
FIG11_PAPER = (2.50, -2.50, 50.0)  # deg, deg, m


def _fmt_eigs(ev):
    return ", ".join(f"{e.real:.4f}{e.imag:+.4f}j" for e in ev)


def _pairs(ev):
    return [[float(e.real), float(e.imag)] for e in ev]


def section(out_dir: str | PathLike, *, quick: bool) -> list[Claim]:
    """Check the paper's stability claims and write the section's figures.

    Uses :func:`analysis.paper.check_paper_equations` (Eq. 17-19 as printed vs derived),
    :func:`analysis.portrait.find_phase_portrait` (Fig. 11) and
    :func:`analysis.stability.stability_map` (gain map, ``K_T`` -6..10 x ``K_A`` -3..10).

    Parameters
    ----------
    out_dir : pathlib.Path
        Folder the PNGs are written into.
    quick : bool
        Smaller gain grid (15 x 15 instead of 80 x 80) and shorter, coarser trajectories.

    Returns
    -------
    list of platoon.reproduce.Claim
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    import numpy as np
    from matplotlib.figure import Figure

    from analysis.paper import check_paper_equations
    from analysis.plotting import plot_eigenvalues, plot_phase_portrait, plot_stability_map
    from analysis.portrait import find_phase_portrait
    from analysis.relative import RelativeModel
    from analysis.stability import stability_map, stability_verdict

    claims = []
    model = RelativeModel(k_target=2.0, k_attacker=4.0, lateral="sine", velocity="downstream")

    # --- Sec. 3.2, Eq. 19: eigenvalues at lambda_eq = 15 deg ---------------------------------
    check = check_paper_equations(V_D, R_D, LAMBDA_EQ_DEG)
    omega_15 = check.omega_for_lambda_eq
    eq15 = model.equilibrium(v=V_D, r_d=R_D, omega=omega_15)
    ev_ours = np.asarray(eq15.eigenvalues)
    ev_paper = np.asarray(check.eigenvalues)
    eq15_deg = [math.degrees(eq15.state[0]), math.degrees(eq15.state[1]), float(eq15.state[2])]
    ours_negative = bool(np.all(ev_ours.real < 0))
    agree = bool(np.allclose(np.sort_complex(ev_ours), np.sort_complex(ev_paper), rtol=1e-8, atol=1e-10))
    art = plot_eigenvalues(
        [ev_paper, eq15, model.equilibrium(v=V_D, r_d=R_D, omega=math.radians(OMEGA_FIG11_DEG))],
        ax=Figure(figsize=(5.5, 4.2), layout="constrained").subplots(),
        labels=["paper Eq. 19 roots, lambda_eq = 15 deg",
                "toolkit Jacobian, omega = 17.80 deg/s (lambda_eq = 15 deg)",
                "toolkit Jacobian, omega = 3 deg/s (Fig. 11)"],
    )
    save_figure_atomic(art.figure, out_dir / "eigenvalues.png", dpi=110)
    verdict = "reproduced" if (ours_negative and check.all_negative and agree) else (
        "partly reproduced" if ours_negative or check.all_negative else "not reproduced")
    claims.append(Claim(
        where="Sec. 3.2, Eq. 19",
        claim="all eigenvalues have negative real parts at v_d = 30 m/s, r_d = 50 m, lambda_eq = 15 deg",
        paper="real parts of the roots of Eq. 19 all negative (no values printed)",
        toolkit=(f"toolkit eigenvalues {_fmt_eigs(ev_ours)} 1/s at its equilibrium "
                 f"[{eq15_deg[0]:.2f} deg, {eq15_deg[1]:.2f} deg, {eq15_deg[2]:.1f} m] for "
                 f"omega = {math.degrees(omega_15):.2f} deg/s (the turn rate lambda_eq = 15 deg implies); "
                 f"roots of Eq. 19 as printed {_fmt_eigs(ev_paper)} 1/s "
                 f"({'identical' if agree else 'DIFFERENT'})"),
        verdict=verdict,
        quantity="eigenvalues of the Jacobian of Eq. 15 at the nominal equilibrium (1/s), and the roots of Eq. 19",
        figure="eigenvalues.png",
        values={"eigenvalues_toolkit": _pairs(ev_ours), "eigenvalues_paper_eq19": _pairs(ev_paper),
                "equilibrium_state": [float(x) for x in eq15.state],
                "omega_rad_s": float(omega_15), "spectral_abscissa": float(eq15.spectral_abscissa)},
    ))

    # --- Sec. 4.1, Fig. 11: six trajectories ---------------------------------------------------
    portrait = find_phase_portrait(
        model, v=V_D, r_d=R_D, omega=math.radians(OMEGA_FIG11_DEG),
        t_final=40.0 if quick else 80.0, n_points=300 if quick else 1000,
    )
    eq = np.asarray(portrait.equilibrium.state)
    eq_deg = [math.degrees(eq[0]), math.degrees(eq[1]), float(eq[2])]
    # The paper prints two decimals in degrees and one in metres.
    matches_print = (abs(eq_deg[0] - FIG11_PAPER[0]) <= 0.005 and abs(eq_deg[1] - FIG11_PAPER[1]) <= 0.005
                     and abs(eq_deg[2] - FIG11_PAPER[2]) <= 0.05)
    n_conv = sum(tr.converged for tr in portrait.trajectories)
    # The layout of kind="both" on a Figure without pyplot: the 3-D view, then the slices.
    fig = Figure(figsize=(4.2 * 4, 4.2), layout="constrained")
    plot_phase_portrait(portrait, kind="3d", ax=fig.add_subplot(1, 4, 1, projection="3d"),
                        n=13 if quick else 19)
    plot_phase_portrait(portrait, kind="slices", ax=[fig.add_subplot(1, 4, 2 + i) for i in range(3)],
                        n=13 if quick else 19)
    save_figure_atomic(fig, out_dir / "fig11_phase_portrait.png", dpi=110)
    dists = portrait.final_distances
    if matches_print and n_conv == len(portrait.trajectories):
        verdict = "reproduced"
    elif matches_print or n_conv > 0:
        verdict = "partly reproduced"
    else:
        verdict = "not reproduced"
    claims.append(Claim(
        where="Sec. 4.1, Fig. 11",
        claim="omega_d = 3 deg/s, v_d = 30 m/s, r_d = 50 m: six trajectories from different initial "
              "states converge to the equilibrium [2.50 deg, -2.50 deg, 50.0 m]",
        paper="6 of 6 converge to [2.50 deg, -2.50 deg, 50.0 m]",
        toolkit=(f"{n_conv} of {len(portrait.trajectories)} converge to "
                 f"[{eq_deg[0]:.4f} deg, {eq_deg[1]:.4f} deg, {eq_deg[2]:.4f} m]; final distances "
                 f"{', '.join(f'{d:.1e}' for d in dists)} after {portrait.trajectories[0].t[-1]:.0f} s"),
        verdict=verdict,
        quantity="equilibrium of Eq. 15 (deg, deg, m); final distance of each trajectory to it, "
                 "norm([d lambda_prev / 1 rad, d lambda_k / 1 rad, d rho / r_d]) (dimensionless)",
        figure="fig11_phase_portrait.png",
        values={"equilibrium_state": eq.tolist(), "final_distances": dists.tolist(),
                "converged": [bool(tr.converged) for tr in portrait.trajectories],
                "initial_states": [tr.initial_state.tolist() for tr in portrait.trajectories]},
    ))

    # --- Eq. 17, 18, 19 as printed vs the toolkit's derivation --------------------------------
    titles = {"17": "system matrix A at [lambda_eq, -lambda_eq, r_d]",
              "18": "A written with alpha = v_d cos lambda_eq, beta = v_d sin lambda_eq",
              "19": "characteristic polynomial f(s) = det(A - sI)"}
    for key in ("17", "18", "19"):
        ec = check.equations[key]
        claims.append(Claim(
            where=f"Sec. 3.2, Eq. {key}" + (" (polynomial)" if key == "19" else ""),
            claim=f"Eq. {key}: {titles[key]} (as printed)",
            paper=f"Eq. {key} as printed",
            toolkit=(("equals" if ec.matches else "differs from") + " the toolkit's SymPy derivation "
                     f"(difference {ec.difference}) under: {ec.conditions}. {ec.statement}"),
            verdict="reproduced" if ec.matches else "not reproduced",
            quantity="sympy.simplify(printed - derived)",
            figure=None,
            values={"matches": bool(ec.matches), "difference": ec.difference},
        ))

    # --- Eq. 16: where the symmetric equilibrium exists (gain map) ----------------------------
    n = 15 if quick else 80
    # Negative gains included so that the map shows the stability boundary.
    kt = np.linspace(-6.0, 10.0, n)
    ka = np.linspace(-3.0, 10.0, n)
    omega3 = math.radians(OMEGA_FIG11_DEG)
    da = stability_map(model, grid={"k_target": kt, "k_attacker": ka}, v=V_D, r_d=R_D, omega=omega3)
    art = plot_stability_map(da, ax=Figure(figsize=(6, 4.8), layout="constrained").subplots(),
                             title="Sine/downstream law, v = 30 m/s, r_d = 50 m, omega = 3 deg/s")
    # The line K_A - K_T = 2, where the paper's symmetric equilibrium exists.
    line = np.array([-5.0, 8.0])
    art.ax.plot(line, line + 2.0, "m--", lw=1.2, label="K_A - K_T = 2 (symmetric equilibrium, Eq. 16)")
    art.ax.legend(handles=art.legend.legend_handles + [art.ax.lines[-1]], fontsize=7, loc="lower right")
    save_figure_atomic(art.figure, out_dir / "stability_map_gains.png", dpi=110)
    sa = np.asarray(da.values)
    map_verdict = stability_verdict(da).values  # tolerance-aware: stable / marginal / unstable
    frac_stable = float(np.mean(map_verdict == "stable"))
    pos = np.ix_(kt >= 0.1, ka >= 0.1)
    positive_stable = bool(np.all(map_verdict[pos] == "stable"))
    # Symmetry of the nominal equilibrium on a few gain pairs: on and off the line K_A - K_T = 2.
    probes = [(2.0, 4.0), (1.0, 3.0), (3.0, 5.0), (1.0, 4.0), (2.0, 5.0), (4.0, 4.0)]
    asym = {}
    for a, b in probes:
        e = RelativeModel(k_target=a, k_attacker=b).equilibrium(v=V_D, r_d=R_D, omega=omega3)
        asym[f"{a:g},{b:g}"] = {"rho_minus_r_d_m": float(e.state[2] - R_D),
                                "lambda_sum_rad": float(e.state[0] + e.state[1])}
    on_line = all(abs(asym[f"{a:g},{b:g}"]["rho_minus_r_d_m"]) < 1e-6 and
                  abs(asym[f"{a:g},{b:g}"]["lambda_sum_rad"]) < 1e-9 for a, b in probes if b - a == 2)
    off_line = all(abs(asym[f"{a:g},{b:g}"]["rho_minus_r_d_m"]) > 1e-3 for a, b in probes if b - a != 2)
    sa_eq = RelativeModel(lateral="small_angle").equilibrium(v=V_D, r_d=R_D, omega=omega3)
    sa_deg = [math.degrees(sa_eq.state[0]), math.degrees(sa_eq.state[1]), float(sa_eq.state[2])]
    off_txt = ", ".join(f"(K_T, K_A) = ({k}): rho - r_d = {d['rho_minus_r_d_m']:+.3f} m"
                        for k, d in asym.items() if float(k.split(",")[1]) - float(k.split(",")[0]) != 2)
    claims.append(Claim(
        where="Sec. 3.2, Eq. 16",
        claim="the equilibrium is [lambda_eq, -lambda_eq, r_d] (stated for the law in general)",
        paper="[lambda_eq, -lambda_eq, r_d], lambda_eq = f(omega_d)",
        toolkit=(f"holds only for K_A - K_T = 2 (symbolic condition: {check.symmetric_equilibrium_condition}); "
                 f"numerically on the line: {'yes' if on_line else 'NO'}; off it: {off_txt}; small-angle law "
                 f"(Eq. 8) at K_T = 2, K_A = 4: [{sa_deg[0]:.4f} deg, {sa_deg[1]:.4f} deg, {sa_deg[2]:.5f} m]. "
                 f"Gain map K_T -6..10 x K_A -3..10 at omega = 3 deg/s: {100 * frac_stable:.1f} % of "
                 f"{sa.size} points stable, {int((map_verdict == 'marginal').sum())} marginal, "
                 f"{int((map_verdict == 'unstable').sum())} unstable, "
                 f"{int((map_verdict == '').sum())} without equilibrium; stable everywhere with both gains "
                 f"in 0.1..10: {'yes' if positive_stable else 'NO'}"),
        verdict="partly reproduced" if on_line and off_line else "not reproduced",
        quantity="rho - r_d (m) and lambda_prev + lambda_k (rad) at the nominal equilibrium; "
                 "spectral abscissa (1/s) over the gains",
        figure="stability_map_gains.png",
        values={"symmetric_condition": check.symmetric_equilibrium_condition, "probes": asym,
                "small_angle_state": [float(x) for x in sa_eq.state],
                "fraction_stable": frac_stable, "grid_points": int(sa.size),
                "positive_gains_all_stable": positive_stable},
    ))
    return claims
