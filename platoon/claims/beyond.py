"""``beyond`` section of ``platoon reproduce``: what the paper left open, answered by the toolkit.

The paper proves the stability of one predecessor/follower pair (Eq. 14-19). These rows say what
the toolkit finds for the whole platoon, each with its quantity and an independent check:

* string stability at straight flight: the SymPy condition ``K_A - K_T >= 2`` and where the
  paper's ``K_T = 2, K_A = 4`` lie (on it), checked by the exact ``||G||_inf`` of both sides;
* the time-domain amplification down a simulated chain (scenario ``string``) against
  ``|G(j w)|``;
* the probability of instability with uncertain gains (Stengel and Ray), with its
  Clopper-Pearson interval;
* the delay margin of the pair loop, exact and from a Pade model.

Figures: ``string_bode.png``, ``string_stability_map.png``, ``string_amplification.png``,
``robustness_map.png``, ``delay_margin_map.png``. Only library calls: :mod:`analysis` and
:mod:`platoon.chain_response`.
"""
from __future__ import annotations

import math
from pathlib import Path

from analysis.files import save_figure_atomic
from platoon.reproduce import Claim

V, R_D, OMEGA_DEG = 30.0, 50.0, 3.0
NOT_IN_PAPER = "not addressed (the paper analyses one pair)"
BODE_SIZE, MAP_SIZE = (6.0, 4.0), (6.0, 4.8)  # inches, as the plot_* defaults


def _axes(figsize):
    """One Axes on a ``matplotlib.figure.Figure`` (no pyplot state, no backend selected)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained").subplots()


def _save(art, path):
    save_figure_atomic(art.figure, path, dpi=110)


def section(out_dir: Path, *, quick: bool) -> list:
    """String stability, time-domain amplification, stochastic robustness and delay margins.

    Parameters
    ----------
    out_dir : pathlib.Path
        Folder the PNGs are written into.
    quick : bool
        Smaller maps and samples, and an 8-agent 60 s chain instead of 20 agents over 90 s.

    Returns
    -------
    list of platoon.reproduce.Claim
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    import numpy as np
    from scipy import stats

    from analysis import (
        RelativeModel,
        delay_margin_map,
        margins,
        probability_of_instability,
        robustness_map,
        string_stability,
        string_stability_condition,
        string_stability_map,
    )
    from analysis.plotting import (
        plot_delay_margin_map,
        plot_robustness_map,
        plot_string_amplification,
        plot_string_bode,
        plot_string_stability_map,
    )
    from platoon.chain_response import measure_string_amplification

    claims = []
    n = 15 if quick else 80
    grid = {"k_target": np.linspace(0.1, 10.0, n), "k_attacker": np.linspace(0.1, 10.0, n)}
    paper = RelativeModel(2.0, 4.0)

    # --- string stability, straight flight ---------------------------------------------------
    cond = string_stability_condition()
    sides = {(kt, ka): string_stability(RelativeModel(kt, ka), v=V, r_d=R_D) for kt, ka in
             ((2.0, 4.0), (1.0, 4.0), (4.0, 4.0))}
    _save(plot_string_bode(list(sides.values()), ax=_axes(BODE_SIZE)), out_dir / "string_bode.png")
    da = string_stability_map(paper, grid, v=V, r_d=R_D, omega=0.0)
    _save(plot_string_stability_map(da, ax=_axes(MAP_SIZE)), out_dir / "string_stability_map.png")
    kt, ka = np.meshgrid(grid["k_target"], grid["k_attacker"], indexing="ij")
    pair_stable = da.pair_stable.values
    away = pair_stable & (np.abs(ka - kt - 2) > 1e-6)
    agree = bool(np.array_equal(da.string_stable.values[away], (ka - kt >= 2)[away]))
    h_paper, h_out = sides[(2.0, 4.0)].hinf, sides[(4.0, 4.0)].hinf
    ok = agree and abs(h_paper - 1) < 1e-9 and sides[(1.0, 4.0)].string_stable and h_out > 1
    claims.append(Claim(
        where="beyond: string stability", claim="does a lateral disturbance grow down the chain? "
        "(straight flight, predecessor -> follower turn rate = cross-track)",
        paper=NOT_IN_PAPER,
        toolkit=f"string stable iff {cond.condition} (SymPy, where the pair is stable); the paper's "
                f"K_T = 2, K_A = 4 lie exactly on the boundary: ||G||_inf = {h_paper:.6f} (peak at w = 0, "
                f"|G(jw)| < 1 for w > 0); K_T = 4, K_A = 4: ||G||_inf = {h_out:.4f} at "
                f"{sides[(4.0, 4.0)].peak_frequency:.3f} rad/s; map and condition agree on "
                f"{int(away.sum())} stable grid points: {agree}",
        verdict="reproduced" if ok else "not reproduced",
        quantity="||G||_inf of the predecessor -> follower turn-rate transfer at v = 30 m/s, r_d = 50 m (-)",
        figure="string_stability_map.png",
        values={"hinf_paper": h_paper, "hinf_kt4_ka4": h_out, "map_agrees": agree,
                "boundary": str(cond.boundary)}))

    # --- time domain --------------------------------------------------------------------------
    over = {"platoons.0.agents": 8, "duration_s": 60.0} if quick else {}
    t_from = 40.0 if quick else 60.0
    runs = [measure_string_amplification(k_target=k, k_attacker=4.0, overrides=over, t_from=t_from)
            for k in (2.0, 4.0)]
    _save(plot_string_amplification([r.peaks for r in runs], [r.predicted for r in runs],
                                    labels=[f"K_T={r.k_target:g}, K_A=4" for r in runs], ax=_axes(BODE_SIZE)),
          out_dir / "string_amplification.png")
    err = max(r.max_relative_error for r in runs)
    claims.append(Claim(
        where="beyond: string stability (time domain)",
        claim=f"simulated chain of {runs[0].peaks.size} agents, the leader weaving at "
              f"{runs[0].frequency:.2f} rad/s: amplification per agent equals |G(jw)|",
        paper=NOT_IN_PAPER,
        toolkit=f"K_T=2: measured {np.mean(runs[0].amplification):.4f} per agent vs |G| = {runs[0].predicted:.4f}; "
                f"K_T=4: {np.mean(runs[1].amplification):.4f} vs {runs[1].predicted:.4f}; tail/leader "
                f"{runs[0].peaks[-1] / runs[0].peaks[0]:.3g} and {runs[1].peaks[-1] / runs[1].peaks[0]:.3g}; "
                f"largest error {100 * err:.2f} %",
        verdict="reproduced" if err < 0.02 else "not reproduced",
        quantity="ratio of the peak cross-track deviations of consecutive agents after the transient (-)",
        figure="string_amplification.png",
        values={"max_relative_error": err, "predicted": [r.predicted for r in runs],
                "amplification_mean": [float(np.mean(r.amplification)) for r in runs]}))

    # --- stochastic robustness ----------------------------------------------------------------
    samples = 20000 if quick else 100000
    omega = math.radians(OMEGA_DEG)
    dist = {"k_target": stats.norm(2.0, 0.4), "k_attacker": stats.norm(4.0, 0.8)}
    res = {c: probability_of_instability(paper, distributions=dist, samples=samples, seed=10, criterion=c,
                                         v=V, r_d=R_D, omega=omega) for c in ("stability", "string_stability")}
    rmap = robustness_map(paper, {"k_target": grid["k_target"][::2] if not quick else grid["k_target"],
                                  "k_attacker": grid["k_attacker"][::2] if not quick else grid["k_attacker"]},
                          gain_sigma=0.2, samples=300 if quick else 2000, seed=10, criterion="string_stability",
                          v=V, r_d=R_D, omega=omega)
    _save(plot_robustness_map(rmap, ax=_axes(MAP_SIZE)), out_dir / "robustness_map.png")
    ps, pss = res["stability"], res["string_stability"]
    # check: at straight flight the string-stable region is K_A > 0, -K_A < K_T <= K_A - 2, so
    # the probability is a one-dimensional integral over K_A
    from scipy import integrate

    straight = probability_of_instability(paper, distributions=dist, samples=samples, seed=11,
                                          criterion="string_stability", v=V, r_d=R_D, omega=0.0)
    exact = 1 - integrate.quad(lambda a: dist["k_attacker"].pdf(a) * max(
        0.0, dist["k_target"].cdf(a - 2) - dist["k_target"].cdf(-a)), 1, np.inf)[0]
    inside = straight.interval[0] <= exact <= straight.interval[1]
    claims.append(Claim(
        where="beyond: stochastic robustness",
        claim="probability of instability with the gains 20 % uncertain (normal), v = 30 m/s, r_d = 50 m, "
              "omega = 3 deg/s",
        paper=NOT_IN_PAPER,
        toolkit=f"unstable pair: {ps.probability:.4g} (95 % CI {ps.interval[0]:.3g}..{ps.interval[1]:.3g}); "
                f"not string stable: {pss.probability:.4f} ({pss.interval[0]:.4f}..{pss.interval[1]:.4f}), "
                f"{samples} samples: the pair is robust, the string property is a coin toss at the paper's gains "
                f"(check at straight flight: {straight.probability:.4f}, exact integral {exact:.4f})",
        verdict="reproduced" if inside else "not reproduced",
        quantity="fraction of Monte Carlo samples (-), exact Clopper-Pearson interval",
        figure="robustness_map.png",
        values={"stability": ps.to_dict(), "string_stability": pss.to_dict(),
                "straight_check": {"monte_carlo": straight.probability, "exact": exact}}))

    # --- delay margin -------------------------------------------------------------------------
    m = margins(paper, v=V, r_d=R_D, omega=0.0)
    mt = margins(paper, v=V, r_d=R_D, omega=omega)
    dmap = delay_margin_map(paper, grid, v=V, r_d=R_D, omega=0.0)
    _save(plot_delay_margin_map(dmap, ax=_axes(MAP_SIZE)), out_dir / "delay_margin_map.png")
    agree = abs(m.delay_margin_s - m.delay_margin_pade_s) <= 1e-4 * m.delay_margin_s
    claims.append(Claim(
        where="beyond: delay margin",
        claim="largest sensing/communication delay in the pair loop before instability",
        paper=NOT_IN_PAPER,
        toolkit=f"{m.delay_margin_s:.4f} s at straight flight ({mt.delay_margin_s:.4f} s at 3 deg/s); phase "
                f"margin {m.phase_margin_deg:.2f} deg at {m.crossover_frequency:.3f} rad/s; Pade (order 10) "
                f"bisection {m.delay_margin_pade_s:.4f} s",
        verdict="reproduced" if agree else "not reproduced",
        quantity="delay margin of the loop broken at the follower's turn-rate command (s), v = 30 m/s, r_d = 50 m",
        figure="delay_margin_map.png",
        values=m.to_dict()))
    return claims
