"""Phase portraits of the relative-frame platoon model (paper Sec. 4.1, Fig. 11).

Computing only (no matplotlib): :func:`find_phase_portrait` integrates trajectories of the
relative-frame dynamics (Eq. 14-15) from several initial states, records whether each one
reaches the equilibrium (Eq. 16), and samples the vector field on a 3-D grid;
:meth:`PhasePortrait.slice_field` samples it on a 2-D plane with the third state held fixed
(the value is recorded, so a plot can say which slice it shows). Drawing is done by
:func:`analysis.plotting.plot_phase_portrait`.

State order everywhere: ``[lambda_prev, lambda_k, rho]`` (rad, rad, m).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike

from analysis.angles import wrap_angle

if TYPE_CHECKING:
    from analysis.relative import RelativeModel

__all__ = [
    "STATE_NAMES",
    "STATE_UNITS",
    "Trajectory",
    "VectorFieldSlice",
    "PhasePortrait",
    "default_initial_states",
    "find_phase_portrait",
]

#: Names of the relative-frame states, in state order (Eq. 14).
STATE_NAMES = ("lambda_prev", "lambda_k", "rho")
#: SI units of the states.
STATE_UNITS = ("rad", "rad", "m")


@dataclass(frozen=True)
class Trajectory:
    """One integrated trajectory of the relative-frame model.

    Attributes
    ----------
    t : ndarray, shape (m,)
        Times (s), starting at 0.
    states : ndarray, shape (m, 3)
        ``[lambda_prev, lambda_k, rho]`` (rad, rad, m) at each time.
    initial_state : ndarray, shape (3,)
        The initial state (rad, rad, m).
    left_physical_range : bool
        True if the trajectory was stopped by the event ``rho <= rho_min`` (the two agents
        collide or the relative frame is undefined); then ``converged`` is False.
    final_error : ndarray, shape (3,)
        ``states[-1] - equilibrium.state`` (rad, rad, m), the angle differences wrapped to
        (-pi, pi] (a heading is defined modulo 2 pi).
    final_distance : float
        Dimensionless distance to the equilibrium at the last time,
        ``norm([d lambda_prev / 1 rad, d lambda_k / 1 rad, d rho / r_d])``.
    converged : bool
        ``final_distance <= tol`` and the trajectory stayed in the physical range.
    status : str
        Message of :func:`scipy.integrate.solve_ivp`.
    """

    t: np.ndarray
    states: np.ndarray
    initial_state: np.ndarray
    left_physical_range: bool
    final_error: np.ndarray
    final_distance: float
    converged: bool
    status: str = ""

    def to_dict(self) -> dict:
        """Summary without the time history (JSON-ready, SI units)."""
        return {
            "initial_state": self.initial_state.tolist(),
            "final_state": self.states[-1].tolist(),
            "final_error": self.final_error.tolist(),
            "final_distance": float(self.final_distance),
            "converged": bool(self.converged),
            "left_physical_range": bool(self.left_physical_range),
            "t_final": float(self.t[-1]),
        }


@dataclass(frozen=True)
class VectorFieldSlice:
    """The vector field of two states on a 2-D grid, the third state held fixed.

    Attributes
    ----------
    plane : tuple of str
        The two plotted states (names from :data:`STATE_NAMES`), horizontal then vertical.
    fixed : dict
        ``{name: value}`` of the state held fixed (SI: rad or m).
    x, y : ndarray, shape (nx,), (ny,)
        Grid values of ``plane[0]`` and ``plane[1]`` (SI).
    u, w : ndarray, shape (ny, nx)
        Time derivatives of ``plane[0]`` and ``plane[1]`` at each grid point (rad/s or m/s);
        row index is ``y``, column index is ``x`` (the layout of ``matplotlib.quiver``).
    derivative : ndarray, shape (ny, nx, 3)
        The full state derivative at each grid point (rad/s, rad/s, m/s); the fixed state's
        own derivative is not zero in general: a trajectory does not stay in the slice.
    """

    plane: tuple
    fixed: dict
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    w: np.ndarray
    derivative: np.ndarray


@dataclass
class PhasePortrait:
    """Trajectories, equilibrium and vector-field samples of one parameter set (Fig. 11).

    Attributes
    ----------
    model : analysis.relative.RelativeModel
        The model integrated.
    params : dict
        ``{"v": m/s, "r_d": m, "omega": rad/s}``.
    equilibrium : analysis.relative.Equilibrium
        The nominal equilibrium (Eq. 16) the trajectories are compared with.
    trajectories : list of Trajectory
        One per initial state.
    field_points : ndarray, shape (m, 3)
        3-D grid points where the field was sampled (rad, rad, m).
    field_vectors : ndarray, shape (m, 3)
        The state derivative at ``field_points`` (rad/s, rad/s, m/s).
    tol : float
        Convergence tolerance on ``Trajectory.final_distance`` (dimensionless).
    bounds : ndarray, shape (2, 3)
        Low and high corner (rad, rad, m) of the box holding every trajectory and the
        equilibrium, padded by 10 %: the default extent of the field samples and slices.
    """

    model: object
    params: dict
    equilibrium: object
    trajectories: list
    field_points: np.ndarray
    field_vectors: np.ndarray
    tol: float
    bounds: np.ndarray = field(default=None)

    @property
    def all_converged(self) -> bool:
        """True if every trajectory reached the equilibrium."""
        return all(tr.converged for tr in self.trajectories)

    @property
    def final_distances(self) -> np.ndarray:
        """``Trajectory.final_distance`` of each trajectory, shape (k,) (dimensionless)."""
        return np.array([tr.final_distance for tr in self.trajectories])

    def slice_field(
        self,
        plane: Sequence[str] = ("lambda_prev", "rho"),
        fixed: dict | None = None,
        n: int = 21,
        ranges: dict | None = None,
    ) -> VectorFieldSlice:
        """Sample the vector field on a 2-D plane with the third state held fixed.

        Parameters
        ----------
        plane : pair of str
            The two states on the horizontal and vertical axes, from :data:`STATE_NAMES`.
        fixed : dict, optional
            ``{third_state: value}`` (SI: rad or m); default the equilibrium's value.
        n : int
            Grid points per axis (>= 2).
        ranges : dict, optional
            ``{name: (low, high)}`` (SI) for the plotted states; default the extent of the
            trajectories and the equilibrium, padded by 10 %.

        Returns
        -------
        VectorFieldSlice
        """
        plane = tuple(plane)
        if len(plane) != 2 or len(set(plane)) != 2 or any(p not in STATE_NAMES for p in plane):
            raise ValueError(
                f"plane must be two different names from {STATE_NAMES}, got {plane!r}"
            )
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 2:
            raise ValueError(f"n must be an integer >= 2, got {n!r}")
        (third,) = [s for s in STATE_NAMES if s not in plane]
        i3 = STATE_NAMES.index(third)
        if fixed is None:
            fixed = {third: float(self.equilibrium.state[i3])}
        else:
            if set(fixed) != {third}:
                raise ValueError(
                    f"fixed must give exactly the state not in the plane, {{{third!r}: value}}, "
                    f"got keys {sorted(fixed)}"
                )
            value = float(fixed[third])
            if not np.isfinite(value) or (third == "rho" and value <= 0):
                raise ValueError(
                    f"fixed[{third!r}] must be finite{' and > 0 m' if third == 'rho' else ''}, "
                    f"got {fixed[third]!r}"
                )
            fixed = {third: value}
        ranges = dict(ranges or {})
        unknown = set(ranges) - set(plane)
        if unknown:
            raise ValueError(f"ranges may only name the plotted states {plane}, got {sorted(unknown)}")
        axes = []
        for name in plane:
            i = STATE_NAMES.index(name)
            lo, hi = ranges.get(name, (self.bounds[0, i], self.bounds[1, i]))
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise ValueError(f"ranges[{name!r}] must be finite (low, high) with high > low, got {(lo, hi)}")
            if name == "rho":
                lo = max(lo, 1e-3 * self.params["r_d"])
            axes.append(np.linspace(lo, hi, n))
        x, y = axes
        X, Y = np.meshgrid(x, y)  # (ny, nx)
        pts = np.empty(X.shape + (3,))
        pts[..., STATE_NAMES.index(plane[0])] = X
        pts[..., STATE_NAMES.index(plane[1])] = Y
        pts[..., i3] = fixed[third]
        d = np.asarray(self.model.rhs(pts.reshape(-1, 3), **self.params)).reshape(pts.shape)
        return VectorFieldSlice(
            plane=plane,
            fixed=fixed,
            x=x,
            y=y,
            u=d[..., STATE_NAMES.index(plane[0])],
            w=d[..., STATE_NAMES.index(plane[1])],
            derivative=d,
        )

    def to_dict(self) -> dict:
        """Summary (JSON-ready, SI units): equilibrium state and each trajectory's outcome."""
        return {
            "params": dict(self.params),
            "equilibrium": np.asarray(self.equilibrium.state).tolist(),
            "all_converged": self.all_converged,
            "tol": self.tol,
            "trajectories": [tr.to_dict() for tr in self.trajectories],
        }


def default_initial_states(equilibrium_state: ArrayLike, r_d: float) -> np.ndarray:
    """Six initial states spread around an equilibrium, like the paper's Fig. 11.

    Parameters
    ----------
    equilibrium_state : array_like, shape (3,)
        ``[lambda_prev, lambda_k, rho]`` (rad, rad, m).
    r_d : float
        Desired separation (m); sets the spread in ``rho``.

    Returns
    -------
    ndarray, shape (6, 3)
        Initial states (rad, rad, m): headings off by up to 40 deg, separations from
        0.4 to 1.8 ``r_d``.
    """
    eq = np.asarray(equilibrium_state, dtype=float)
    offsets = np.array(
        [
            [np.radians(30.0), np.radians(-20.0), 0.6],
            [np.radians(-30.0), np.radians(25.0), 0.8],
            [np.radians(20.0), np.radians(35.0), -0.5],
            [np.radians(-25.0), np.radians(-30.0), -0.6],
            [np.radians(40.0), np.radians(10.0), 0.2],
            [np.radians(-10.0), np.radians(-40.0), 0.4],
        ]
    )
    out = eq + offsets * np.array([1.0, 1.0, r_d])
    return out


def _check_inputs(v, r_d, omega, t_final, tol, n_points, field_n, method, rho_min):
    """Validate the arguments of :func:`find_phase_portrait`; returns ``(v, r_d, omega, rho_min)``."""
    from analysis.checks import check_parameter, check_real

    v, r_d, omega = (check_parameter(n, x) for n, x in (("v", v), ("r_d", r_d), ("omega", omega)))
    check_real("t_final", t_final, "s", positive=True)
    check_real("tol", tol, positive=True)
    if not isinstance(n_points, (int, np.integer)) or n_points < 2:
        raise ValueError(f"n_points must be an integer >= 2, got {n_points!r}")
    if not isinstance(field_n, (int, np.integer)) or field_n < 2:
        raise ValueError(f"field_n must be an integer >= 2, got {field_n!r}")
    if method not in ("Radau", "BDF", "LSODA"):
        raise ValueError(f"method must be one of 'Radau', 'BDF', 'LSODA' (stiff-capable), got {method!r}")
    if rho_min is None:
        rho_min = 1e-3 * r_d
    rho_min = check_real("rho_min", rho_min, "m", positive=True)
    return v, r_d, omega, rho_min


def _initial_states(initial_states, eq_state, r_d, rho_min):
    """The initial states ``(k, 3)`` (rad, rad, m): the given ones, checked, or the default."""
    if initial_states is None:
        return default_initial_states(eq_state, r_d)
    x0s = np.asarray(initial_states, dtype=float)
    if x0s.ndim == 1:
        x0s = x0s[None, :]
    if x0s.ndim != 2 or x0s.shape[1] != 3 or x0s.shape[0] == 0:
        raise ValueError(
            "initial_states must have shape (k, 3) [lambda_prev, lambda_k, rho] "
            f"(rad, rad, m), got shape {np.shape(initial_states)}"
        )
    if not np.all(np.isfinite(x0s)) or np.any(x0s[:, 2] <= rho_min):
        raise ValueError(
            f"initial_states must be finite with rho > rho_min = {rho_min} m, got {x0s.tolist()}"
        )
    return x0s


def find_phase_portrait(
    model: RelativeModel,
    *,
    v: float,
    r_d: float,
    omega: float,
    initial_states: ArrayLike | None = None,
    t_final: float = 60.0,
    n_points: int = 600,
    tol: float = 1e-4,
    rho_min: float | None = None,
    field_n: int = 6,
    method: str = "Radau",
    rtol: float = 1e-9,
    atol: float = 1e-11,
) -> PhasePortrait:
    """Integrate trajectories of the relative-frame model and sample its vector field (Fig. 11).

    Each trajectory solves ``x' = f(x)`` of Eq. 14-15 (the model's ``rhs``, with its
    analytic ``jacobian`` for the implicit integrator) from one initial state. A terminal
    event stops a trajectory when ``rho`` falls to ``rho_min`` (collision: the relative frame
    is singular at ``rho = 0``). The last state is compared with the nominal equilibrium
    (Eq. 16).

    Parameters
    ----------
    model : analysis.relative.RelativeModel
        The law variant and gains.
    v : float
        Speed of the agent that sets the pair's speed (m/s), > 0.
    r_d : float
        Desired separation (m), > 0.
    omega : float
        Turn rate of the predecessor (rad/s).
    initial_states : array_like, shape (k, 3), optional
        Initial ``[lambda_prev, lambda_k, rho]`` (rad, rad, m), ``rho > 0``; default
        :func:`default_initial_states` (six states).
    t_final : float
        Integration time (s), > 0.
    n_points : int
        Samples per trajectory on a uniform time grid (>= 2); a trajectory stopped by the
        event keeps the samples before the event and ends at the event time.
    tol : float
        Convergence tolerance on the dimensionless final distance, > 0.
    rho_min : float, optional
        Separation (m) at which a trajectory is stopped; default ``1e-3 r_d``.
    field_n : int
        Points per axis of the 3-D vector-field sample grid (>= 2).
    method : str
        Stiff-capable :func:`scipy.integrate.solve_ivp` method: "Radau", "BDF" or "LSODA".
    rtol, atol : float
        Integrator tolerances (relative, and absolute in rad and m).

    Returns
    -------
    PhasePortrait

    Raises
    ------
    ValueError
        Bad parameters, or no equilibrium at these parameters (from ``model.equilibrium``).
    """
    from scipy.integrate import solve_ivp

    v, r_d, omega, rho_min = _check_inputs(v, r_d, omega, t_final, tol, n_points, field_n, method, rho_min)
    params = {"v": float(v), "r_d": float(r_d), "omega": float(omega)}
    eq = model.equilibrium(**params)
    eq_state = np.asarray(eq.state, dtype=float)
    x0s = _initial_states(initial_states, eq_state, r_d, rho_min)

    def f(t, x):
        return model.rhs(x, **params)

    def jac(t, x):
        return model.jacobian(x, **params)

    def collision(t, x):
        return x[2] - rho_min

    collision.terminal = True
    collision.direction = -1

    t_eval = np.linspace(0.0, t_final, n_points)
    scale = np.array([1.0, 1.0, r_d])
    trajectories = []
    for x0 in x0s:
        sol = solve_ivp(
            f, (0.0, t_final), x0, method=method, t_eval=t_eval, events=collision,
            jac=jac, rtol=rtol, atol=atol,
        )
        t, states = sol.t, sol.y.T
        left = sol.status == 1 and len(sol.t_events[0]) > 0
        if left:
            t = np.append(t, sol.t_events[0][0])
            states = np.vstack([states, sol.y_events[0][0]])
        err = states[-1] - eq_state
        # Headings are defined modulo 2 pi: a trajectory that winds once is at the same point.
        err[:2] = wrap_angle(err[:2])
        dist = float(np.linalg.norm(err / scale))
        trajectories.append(
            Trajectory(
                t=t, states=states, initial_state=x0.copy(), left_physical_range=bool(left),
                final_error=err, final_distance=dist,
                converged=bool(not left and sol.status == 0 and dist <= tol),
                status=str(sol.message),
            )
        )

    every = np.vstack([tr.states for tr in trajectories] + [eq_state[None, :]])
    lo, hi = every.min(axis=0), every.max(axis=0)
    pad = 0.1 * np.maximum(hi - lo, np.array([np.radians(1.0), np.radians(1.0), 0.05 * r_d]))
    lo, hi = lo - pad, hi + pad
    lo[2] = max(lo[2], rho_min)
    bounds = np.vstack([lo, hi])
    grids = [np.linspace(lo[i], hi[i], field_n) for i in range(3)]
    pts = np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, 3)
    vecs = np.asarray(model.rhs(pts, **params))
    return PhasePortrait(
        model=model, params=params, equilibrium=eq, trajectories=trajectories,
        field_points=pts, field_vectors=vecs, tol=float(tol), bounds=bounds,
    )
