"""Gain, phase and delay margins of the pair loop broken at the follower's turn-rate command.

The follower's turn rate enters the relative dynamics (Eq. 14) only in the ``lambda_k`` row,
and the law gives it as ``omega_k(x) = omega + lambda_k' - lambda_prev'`` (Eq. 15): with
``K = d omega_k / dx = J[1] - J[0]`` (``J`` the Jacobian of Eq. 15 at the nominal equilibrium,
Eq. 17) the open-loop kinematics are ``A_ol = J - e_2 K`` and the loop broken at the command is

    L(s) = -K (sI - A_ol)^-1 e_2        (closed loop 1 + L(s) = 0  <=>  det(sI - J) = 0).

A sensing or communication delay ``tau`` in the loop multiplies it by ``exp(-s tau)``. It leaves
``|L(j w)|`` unchanged, so the closed loop first loses stability, as ``tau`` grows from 0, at a
gain crossover ``w_i`` (``|L(j w_i)| = 1``), when ``w_i tau`` has eaten its phase margin: the
exact delay margin is ``min_i PM_i / w_i`` (``PM_i`` in rad, in ``(0, 2 pi]``). The crossovers are
the positive roots of ``|N(j w)|^2 - |D(j w)|^2`` in ``w^2`` (batched companion eigenvalues, as
for the string-stability peak). The check uses python-control: ``stability_margins`` on ``L``
and a bisection on the delay with a Pade model of ``exp(-s tau)`` (``control.pade``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from analysis.checks import check_parameter
from analysis.relative import RelativeModel, classify_abscissa
from analysis.strings import (
    _UNITS,
    _check_model,
    _columns,
    _even_square,
    _fixed_attrs,
    _grid_points,
    _linear_pairs,
    _points,
    _polyval,
    _positive_real_roots,
    _transfer_coefficients,
)

if TYPE_CHECKING:  # annotations only; imported lazily where used
    import xarray

__all__ = ["Margins", "margins", "delay_margin_points", "delay_margin_map", "PADE_ORDER"]

#: Order of the Pade model of the delay used by the checks.
PADE_ORDER = 10


def _loops(model, cols, state):
    """Dimensionless loop ``L(sigma)``, ``sigma = s r_d / v``: numerator, denominator (N, 4)."""
    A, _, K, _, ok = _linear_pairs(model, cols, state, "lateral")
    a = cols["v"] / cols["r_d"]
    Kh = K / a[:, None]
    A_ol = A.copy()
    A_ol[:, 1, :] -= Kh
    e2 = np.zeros_like(K)
    e2[:, 1] = 1.0
    num, den = _transfer_coefficients(A_ol, e2, -Kh, np.zeros(K.shape[0]))
    return num, den, ok


def _delay_margin(num, den):
    """Exact delay margin (dimensionless time) and the gain crossovers, batched."""
    Pn, Qd = _even_square(num), _even_square(den)
    m = Qd.shape[1]
    Pn = np.concatenate([np.zeros((Pn.shape[0], m - Pn.shape[1])), Pn], axis=1)
    x = _positive_real_roots(Qd - Pn, np.nan)
    w = np.sqrt(x)
    s = 1j * w
    with np.errstate(invalid="ignore", divide="ignore"):
        Lw = _polyval(num.astype(complex), s) / _polyval(den.astype(complex), s)
        pm = np.mod(np.angle(Lw) + np.pi, 2 * np.pi)  # phase margin at each crossover, rad
        pm = np.where(pm <= 0, 2 * np.pi, pm)
        tau = pm / w
    tau = np.where(np.isfinite(tau), tau, np.inf)
    return tau.min(axis=1), w, pm


@dataclass(frozen=True, eq=False)
class Margins:
    """Stability margins of the pair loop broken at the turn-rate command.

    Attributes
    ----------
    loop : control.TransferFunction
        ``L(s)`` without delay (time in s).
    delay_s : float
        Delay included in the margins below (s).
    gain_margin : float
        Upward gain margin (-, ``inf`` if no phase crossover has ``|L| < 1``), from
        python-control's ``stability_margins(..., returnall=True)`` on ``L`` (``delay_s = 0``)
        or on ``L`` times a Pade model of the delay (order :data:`PADE_ORDER`).
    gain_reduction_margin : float
        Downward gain margin (-, 0 if none): in a turn the open loop has slow poles and the
        loop is conditionally stable, a gain reduced by this factor destabilizes it.
    phase_margin_deg : float
        Phase margin (deg), same source.
    crossover_frequency : float
        Gain crossover frequency of the smallest phase margin (rad/s).
    phase_margin_exact_deg : float
        ``min_i (PM_i - w_i delay)`` from the exact delay (deg).
    delay_margin_s : float
        Largest added delay before instability, exact (s): with ``delay_s`` already in the
        loop, the margin that remains; ``0`` if the loop is already unstable.
    delay_margin_pade_s : float
        The same from a bisection on the delay with the Pade model (s), the check.
    stable : bool
        Closed loop stable with ``delay_s`` (exact: ``delay_margin_s > 0``).
    params : dict
        Operating point and gains.
    """

    loop: object
    delay_s: float
    gain_margin: float
    gain_reduction_margin: float
    phase_margin_deg: float
    crossover_frequency: float
    phase_margin_exact_deg: float
    delay_margin_s: float
    delay_margin_pade_s: float
    stable: bool
    params: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-friendly summary (SI units; ``None`` for infinities)."""
        def f(x):
            x = float(x)
            return x if math.isfinite(x) else None

        return {"gain_margin": f(self.gain_margin),
                "gain_margin_db": f(20 * math.log10(self.gain_margin)) if self.gain_margin > 0 else None,
                "gain_reduction_margin": f(self.gain_reduction_margin),
                "phase_margin_deg": f(self.phase_margin_deg),
                "phase_margin_exact_deg": f(self.phase_margin_exact_deg),
                "crossover_frequency_rad_s": f(self.crossover_frequency),
                "delay_s": self.delay_s, "delay_margin_s": f(self.delay_margin_s),
                "delay_margin_pade_s": f(self.delay_margin_pade_s), "stable": bool(self.stable),
                "params": dict(self.params)}


def _pade_closed_loop_stable(loop, tau, order=PADE_ORDER):
    import control

    if tau <= 0:
        cl = control.feedback(loop, 1)
    else:
        n, d = control.pade(tau, order)
        cl = control.feedback(loop * control.tf(n, d), 1)
    return bool(np.all(np.real(cl.poles()) < 0))


def margins(model: RelativeModel, *, v: float, r_d: float, omega: float = 0.0,
            delay_s: float = 0.0) -> Margins:
    """Gain, phase and delay margins of the pair loop (see the module docstring).

    Parameters
    ----------
    model : RelativeModel
        Gains and law variant.
    v : float
        Speed (m/s), > 0.
    r_d : float
        Desired separation (m), > 0.
    omega : float
        Predecessor's turn rate (rad/s).
    delay_s : float
        Delay already in the loop (s), >= 0.

    Returns
    -------
    Margins

    Examples
    --------
    >>> m = margins(RelativeModel(), v=30.0, r_d=50.0)
    >>> round(m.delay_margin_s, 3), m.stable
    (0.484, True)
    """
    import control

    _check_model(model)
    v = check_parameter("v", v)
    r_d = check_parameter("r_d", r_d)
    omega = check_parameter("omega", omega)
    if isinstance(delay_s, bool) or not isinstance(delay_s, (int, float, np.integer, np.floating)):
        raise TypeError(f"delay_s must be a real number (s), got {delay_s!r}")
    delay_s = float(delay_s)
    if not (math.isfinite(delay_s) and delay_s >= 0):
        raise ValueError(f"delay_s must be a finite number >= 0 (s), got {delay_s}")
    eq = model.equilibrium(v=v, r_d=r_d, omega=omega)
    cols = {"v": np.array([v]), "r_d": np.array([r_d]), "omega": np.array([omega]),
            "k_target": np.array([model.k_target]), "k_attacker": np.array([model.k_attacker])}
    num, den, _ = _loops(model, cols, eq.state[None, :])
    a = v / r_d
    k = np.arange(num.shape[1])
    loop = control.minreal(control.tf(num[0] * a**k, den[0] * a**k), tol=1e-9 * max(1.0, a), verbose=False)
    tau_hat, w_hat, pm = _delay_margin(num, den)
    tau0 = float(tau_hat[0] / a)
    w = w_hat[0] * a
    ok = np.isfinite(w)
    nominal_stable = bool(eq.stable)
    if not nominal_stable:
        tau0 = 0.0
    pm_exact = np.degrees(pm[0][ok] - w[ok] * delay_s)
    pm_exact_deg = float(np.min(pm_exact)) if pm_exact.size else math.inf
    remaining = max(0.0, tau0 - delay_s) if nominal_stable else 0.0
    # python-control: margins of L, or of L times a Pade model of the delay
    lp = loop
    if delay_s > 0:
        n_, d_ = control.pade(delay_s, PADE_ORDER)
        lp = loop * control.tf(n_, d_)
    gms, pms, _, wgs, wps, _ = control.stability_margins(lp, returnall=True)
    gms, pms, wps = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (gms, pms, wps))
    up = gms[np.isfinite(gms) & (gms > 1)]
    down = gms[np.isfinite(gms) & (gms > 0) & (gms < 1)]
    gm = float(up.min()) if up.size else math.inf
    gm_down = float(down.max()) if down.size else 0.0
    if pms.size:
        i = int(np.argmin(pms))
        pmc, wpc = float(pms[i]), float(wps[i])
    else:
        pmc, wpc = math.inf, math.nan
    # the check: bisection on the delay with the Pade model
    if not _pade_closed_loop_stable(loop, 0.0):
        tau_pade = 0.0
    elif not math.isfinite(tau0):
        tau_pade = math.inf
    else:
        lo, hi = 0.0, 2.0 * tau0
        while _pade_closed_loop_stable(loop, hi) and hi < 1e3 * tau0:
            lo, hi = hi, 2 * hi
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _pade_closed_loop_stable(loop, mid) else (lo, mid)
        tau_pade = 0.5 * (lo + hi)
    tau_pade_remaining = max(0.0, tau_pade - delay_s)
    params = {"v": v, "r_d": r_d, "omega": omega, "k_target": model.k_target,
              "k_attacker": model.k_attacker, "lateral": model.lateral, "velocity": model.velocity}
    return Margins(loop=loop, delay_s=delay_s, gain_margin=gm, gain_reduction_margin=gm_down,
                   phase_margin_deg=pmc, crossover_frequency=wpc,
                   phase_margin_exact_deg=pm_exact_deg, delay_margin_s=remaining,
                   delay_margin_pade_s=tau_pade_remaining, stable=bool(remaining > 0), params=params)


def delay_margin_points(model: RelativeModel, *, v, r_d, omega, k_target=None, k_attacker=None) -> np.ndarray:
    """Exact delay margin pointwise (broadcast samples), the fast path of the map.

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults.
    v, r_d, omega : float or array_like
        Speed (m/s, > 0), separation (m, > 0), turn rate (rad/s).
    k_target, k_attacker : float or array_like, optional
        Gains (-).

    Returns
    -------
    numpy.ndarray, broadcast shape
        Delay margin (s): 0 where the pair is unstable without delay, ``inf`` where no delay
        destabilizes it, NaN where no nominal equilibrium exists.
    """
    _check_model(model)
    shape, cols = _columns(model, {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target,
                                   "k_attacker": k_attacker})
    sa, state = _points(model, cols)
    num, den, ok = _loops(model, cols, state)
    tau, _, _ = _delay_margin(num, den)
    tau = tau * cols["r_d"] / cols["v"]
    tau = np.where(classify_abscissa(sa, cols["v"] / cols["r_d"]) == "stable", tau, 0.0)
    tau[~ok] = np.nan
    return tau.reshape(shape)


def delay_margin_map(model: RelativeModel, grid: dict, *, v=None, r_d=None, omega=None,
                     k_target=None, k_attacker=None) -> "xarray.DataArray":
    """Exact delay margin over a 2-D grid of any two of ``k_target, k_attacker, v, r_d, omega``.

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults.
    grid : dict of str to array_like
        Exactly two axes, shapes (n,) and (m,) (gains -, ``v`` m/s, ``r_d`` m, ``omega`` rad/s).
    v, r_d, omega : float, optional
        Fixed values (m/s, m, rad/s) of the parameters not on the grid (required).
    k_target, k_attacker : float, optional
        Fixed gains when not on the grid; default the model's.

    Returns
    -------
    xarray.DataArray, shape (n, m)
        Named ``delay_margin`` (s), as :func:`delay_margin_points`.
    """
    import xarray as xr

    _check_model(model)
    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, P = _grid_points(grid, fixed)
    tau = np.broadcast_to(delay_margin_points(model, **P), (axes[0].size, axes[1].size))
    coords = {n: (n, a, {"units": _UNITS[n]}) for n, a in zip(names, axes)}
    attrs = {"units": "s", "long_name": "delay margin of the pair loop (turn-rate command)",
             "lateral": model.lateral, "velocity": model.velocity, "model": model.name,
             **_fixed_attrs(model, names, fixed)}
    return xr.DataArray(np.array(tau), coords=coords, dims=tuple(names), name="delay_margin", attrs=attrs)
