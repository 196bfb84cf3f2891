"""Stochastic robustness (Stengel and Ray): the probability of instability under uncertainty.

Parameters of the pair (``k_target``, ``k_attacker``, ``v``, ``r_d``, ``omega``) are drawn from
frozen :mod:`scipy.stats` distributions; every sample is judged by the fast pointwise code
(:func:`analysis.stability.spectral_abscissa` for ``criterion="stability"``: the nominal
equilibrium of Eq. 16 exists and every eigenvalue of Eq. 17-19 has a negative real part;
:func:`analysis.strings.hinf_points` for ``criterion="string_stability"``: stable and
``||G||_inf <= 1``). A sample without a nominal equilibrium, or whose verdict is marginal
(:func:`analysis.relative.classify_abscissa`), counts as unstable. The probability
of instability is the fraction of unstable samples, with its exact 95 % Clopper-Pearson
interval (:meth:`scipy.stats.binomtest`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from analysis.checks import check_parameter
from analysis.relative import RelativeModel

if TYPE_CHECKING:  # annotations only; imported lazily where used
    import xarray

__all__ = ["ProbabilityOfInstability", "probability_of_instability", "robustness_map", "CRITERIA"]

#: Criteria of instability.
CRITERIA = ("stability", "string_stability")
_NAMES = ("k_target", "k_attacker", "v", "r_d", "omega")


def _check_model(model):
    if not isinstance(model, RelativeModel):
        raise TypeError(f"model must be an analysis.RelativeModel, got {type(model).__name__}")


def _check_distributions(distributions):
    from scipy import stats

    if not isinstance(distributions, dict):
        raise TypeError(f"distributions must be a dict of parameter name to a frozen scipy.stats "
                        f"distribution, got {type(distributions).__name__}")
    for name, d in distributions.items():
        if name not in _NAMES:
            raise ValueError(f"distributions: {name!r} is not a parameter; accepted names: {_NAMES}")
        if not (hasattr(d, "rvs") and isinstance(getattr(d, "dist", None), (stats.rv_continuous, stats.rv_discrete))):
            raise ValueError(f"distributions[{name!r}] must be a frozen scipy.stats distribution "
                             f"(e.g. scipy.stats.norm(2, 0.2)), got {d!r:.100}")
        if name in ("v", "r_d") and not d.support()[0] >= 0:
            raise ValueError(f"distributions[{name!r}] must have a support in [0, inf) ({name} > 0), got "
                             f"support {d.support()}; use e.g. scipy.stats.truncnorm or lognorm")


def _check_samples(samples):
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    return int(samples)


def _check_criterion(criterion):
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")


def _unstable(model, criterion, params):
    """Boolean array: True where the sample is unstable by ``criterion`` (marginal included)."""
    from analysis.relative import classify_abscissa

    scale = np.asarray(params["v"]) / np.asarray(params["r_d"])
    with np.errstate(invalid="ignore"):
        if criterion == "stability":
            from analysis.stability import spectral_abscissa

            sa = spectral_abscissa(model, **params)
            return classify_abscissa(sa, scale) != "stable"
        from analysis.strings import STRING_TOL, hinf_points

        h, _, sa = hinf_points(model, **params)
        return ~((classify_abscissa(sa, scale) == "stable") & (h <= 1 + STRING_TOL))


def _clopper_pearson(k, n, confidence=0.95):
    from scipy import stats

    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True, eq=False)
class ProbabilityOfInstability:
    """Monte Carlo estimate of the probability of instability.

    Attributes
    ----------
    probability : float
        Fraction of unstable samples (-).
    interval : tuple of float
        95 % Clopper-Pearson interval of the probability (-).
    samples : dict of str to numpy.ndarray
        The drawn parameters, each shape (N,) (SI units: m/s, m, rad/s).
    unstable : numpy.ndarray of bool, shape (N,)
        Verdict per sample.
    criterion : str
        ``"stability"`` or ``"string_stability"``.
    n_samples : int
    seed : int
    fixed : dict
        The parameters held fixed (SI units).
    """

    probability: float
    interval: tuple
    samples: dict
    unstable: np.ndarray
    criterion: str
    n_samples: int
    seed: int
    fixed: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-friendly summary (no per-sample arrays)."""
        return {"probability": self.probability, "interval": list(self.interval),
                "criterion": self.criterion, "n_samples": self.n_samples,
                "n_unstable": int(self.unstable.sum()), "seed": self.seed, "fixed": dict(self.fixed)}


def _fixed_values(model, fixed, distributed):
    values = {}
    for n in _NAMES:
        val = fixed.get(n)
        if n in distributed:
            if val is not None:
                raise ValueError(f"{n} has a distribution; do not also pass {n}={val!r}")
            continue
        if val is None:
            if n in ("k_target", "k_attacker"):
                val = getattr(model, n)
            else:
                raise ValueError(f"{n} is required (a fixed value) when it has no distribution")
        values[n] = check_parameter(n, val)
    return values


def _draw(distributions, samples, rng):
    # fixed order (the parameter order), so one seed gives the same samples
    return {n: np.asarray(distributions[n].rvs(size=samples, random_state=rng), dtype=float)
            for n in _NAMES if n in distributions}


def probability_of_instability(model: RelativeModel, *, distributions: dict, samples: int, seed: int,
                               criterion: str = "stability", **fixed) -> ProbabilityOfInstability:
    """Probability that the pair is unstable when parameters are random.

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults of ``k_target`` and ``k_attacker``.
    distributions : dict of str to scipy.stats frozen distribution
        Any of ``k_target``, ``k_attacker`` (-), ``v`` (m/s), ``r_d`` (m), ``omega`` (rad/s);
        ``v`` and ``r_d`` need a support in ``[0, inf)``.
    samples : int
        Number of Monte Carlo samples, >= 1.
    seed : int
        Seed of :func:`numpy.random.default_rng`.
    criterion : {"stability", "string_stability"}
        What counts as unstable (see the module docstring).
    **fixed : float
        Values of the parameters without a distribution (``v``, ``r_d``, ``omega`` required
        then; gains default to the model's).

    Returns
    -------
    ProbabilityOfInstability

    Examples
    --------
    >>> from scipy import stats
    >>> r = probability_of_instability(RelativeModel(), distributions={"k_attacker": stats.norm(4, 2)},
    ...                                samples=2000, seed=1, v=30.0, r_d=50.0, omega=0.0)
    >>> 0.01 < r.probability < 0.05
    True
    """
    _check_model(model)
    _check_distributions(distributions)
    samples = _check_samples(samples)
    _check_criterion(criterion)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    values = _fixed_values(model, fixed, distributions)
    unknown = sorted(set(fixed) - set(_NAMES))
    if unknown:
        raise TypeError(f"unknown parameters {unknown}; accepted: {_NAMES}")
    rng = np.random.default_rng(int(seed))
    drawn = _draw(distributions, samples, rng)
    bad = [n for n in ("v", "r_d") if n in drawn and np.any(drawn[n] <= 0)]
    params = {**values, **drawn}
    unstable = np.broadcast_to(_unstable(model, criterion, params), (samples,)).copy()
    for n in bad:  # support [0, inf): a zero sample is possible only in theory
        unstable |= drawn[n] <= 0
    k = int(unstable.sum())
    return ProbabilityOfInstability(probability=k / samples, interval=_clopper_pearson(k, samples),
                                    samples=drawn, unstable=unstable, criterion=criterion,
                                    n_samples=samples, seed=int(seed), fixed=values)


def robustness_map(model: RelativeModel, grid: dict, *, gain_sigma: float = 0.2, distributions=None,
                   samples: int = 1000, seed: int = 0, criterion: str = "stability", **fixed) -> "xarray.DataArray":
    """Probability of instability over a grid of nominal gains.

    At every nominal ``(K_T, K_A)`` of the grid the gains are ``K (1 + gain_sigma z)`` with
    ``z`` standard normal (independent for the two gains; the same draws at every grid point,
    so the map is smooth), and the other parameters are fixed or drawn from
    ``distributions``.

    Parameters
    ----------
    model : RelativeModel
        Law variant.
    grid : dict
        ``{"k_target": array (n,), "k_attacker": array (m,)}`` (-), nominal gains.
    gain_sigma : float
        Relative standard deviation of the gains (-), >= 0.
    distributions : dict, optional
        Frozen scipy.stats distributions of ``v``, ``r_d``, ``omega`` (as in
        :func:`probability_of_instability`).
    samples : int
        Samples per grid point, >= 1.
    seed : int
        Seed of :func:`numpy.random.default_rng`.
    criterion : {"stability", "string_stability"}
        What counts as unstable.
    **fixed : float
        ``v`` (m/s), ``r_d`` (m), ``omega`` (rad/s) without a distribution.

    Returns
    -------
    xarray.DataArray, shape (n, m)
        Named ``probability_of_instability`` (-); coordinates ``interval_low`` and
        ``interval_high`` (95 % Clopper-Pearson).
    """
    import xarray as xr

    _check_model(model)
    distributions = {} if distributions is None else distributions
    _check_distributions(distributions)
    if any(n in distributions for n in ("k_target", "k_attacker")):
        raise ValueError("robustness_map: the gains are set by the grid and gain_sigma, not by distributions")
    if not isinstance(grid, dict) or sorted(grid) != ["k_attacker", "k_target"]:
        raise ValueError(f"grid must be {{'k_target': array, 'k_attacker': array}} (nominal gains), got {grid!r:.200}")
    axes = {}
    for n in ("k_target", "k_attacker"):
        a = np.asarray(grid[n], dtype=float)
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"grid[{n!r}] must be a non-empty 1-D array of finite numbers, got {grid[n]!r:.100}")
        axes[n] = a
    if isinstance(gain_sigma, bool) or not isinstance(gain_sigma, (int, float)) or not gain_sigma >= 0:
        raise ValueError(f"gain_sigma must be a number >= 0, got {gain_sigma!r}")
    samples = _check_samples(samples)
    _check_criterion(criterion)
    values = _fixed_values(model, {**fixed, "k_target": 1.0, "k_attacker": 1.0}, distributions)
    del values["k_target"], values["k_attacker"]
    rng = np.random.default_rng(int(seed))
    z = rng.standard_normal((2, samples))
    drawn = _draw(distributions, samples, rng)
    kt = axes["k_target"][:, None, None] * (1 + gain_sigma * z[0])
    ka = axes["k_attacker"][None, :, None] * (1 + gain_sigma * z[1])
    params = {**values, **{n: x[None, None, :] for n, x in drawn.items()}, "k_target": kt, "k_attacker": ka}
    unstable = _unstable(model, criterion, params)
    shape = (axes["k_target"].size, axes["k_attacker"].size, samples)
    counts = np.broadcast_to(unstable, shape).sum(axis=2)
    lo = np.empty(counts.shape)
    hi = np.empty(counts.shape)
    for idx in np.ndindex(counts.shape):
        lo[idx], hi[idx] = _clopper_pearson(counts[idx], samples)
    dims = ("k_target", "k_attacker")
    coords = {n: (n, axes[n], {"units": "1"}) for n in dims}
    coords["interval_low"] = (dims, lo)
    coords["interval_high"] = (dims, hi)
    attrs = {"units": "1", "long_name": f"probability of instability ({criterion})", "criterion": criterion,
             "gain_sigma": float(gain_sigma), "samples": samples, "seed": int(seed),
             "distributions": ", ".join(f"{n}: {d.dist.name}{tuple(round(float(a), 6) for a in d.args)}"
                                        for n, d in distributions.items()),
             "lateral": model.lateral, "velocity": model.velocity}
    for k, val in values.items():
        attrs[k] = val
    return xr.DataArray(counts / samples, coords=coords, dims=dims, name="probability_of_instability",
                        attrs=attrs)
