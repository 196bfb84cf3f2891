"""Algorithm 1 for every platoon at once: trajectory-shaping guidance (Eq. 8-13).

The numbers of the law come from the generated functions of :mod:`platoon.loader`
(``guidance``, ``guidance_small_angle``, ``turn_rate``, ``turn_rate_small_angle``,
``speed_upstream``), evaluated over the batch of B platoons with one call per agent index:
the downstream speed (Eq. 11) propagates from the leader to the tail, the upstream one (Eq. 9)
from the tail to the leader, so the agent index is the only Python loop. Only the dynamic
desired separation (Eq. 12), which is not among the generated functions, is written here.

Shapes: ``B`` platoons, ``n`` agent slots, ``x (B, n, 4)`` = ``[px, py, pz, psi]`` (m, m, m,
rad), commands ``v, omega (B, n)`` (m/s, rad/s), ``active (B, n)`` bool (padding slots False,
the active agents of a platoon first).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from platoon.sensors import KERNEL_MIN_SIZE

if TYPE_CHECKING:
    from platoon.config import GuidanceConfig, LimitsConfig
    from platoon.loader import GeneratedFunctions

__all__ = ["dynamic_separation", "Guidance", "GuidanceCommands"]
def dynamic_separation(P: ArrayLike, r_d_min: float, r_d_max: float, P_min: float,
                       P_max: float) -> np.ndarray:
    """Dynamic desired separation (Eq. 12, Algorithm 1 lines 2-4), clipped to its bounds.

    ``r_d = (r_d,max - r_d,min) / (P_max - P_min) (P - P_max) + r_d,max``, clipped to
    ``[r_d,min, r_d,max]``.

    Parameters
    ----------
    P : array_like
        Position uncertainty: the largest px or py variance of the platoon's agents (m^2).
    r_d_min, r_d_max : float
        Bounds of the desired separation (m), ``r_d_min <= r_d_max``.
    P_min, P_max : float
        Expected minimum and maximum variance (m^2), ``P_min < P_max``.

    Returns
    -------
    numpy.ndarray
        ``r_d`` (m), same shape as ``P``.

    Examples
    --------
    >>> float(dynamic_separation(200.5, 50.0, 54.0, 1.0, 400.0))
    52.0
    """
    if not P_max > P_min:
        raise ValueError(f"P_max must be > P_min (m^2), got P_min={P_min!r}, P_max={P_max!r}")
    if not r_d_max >= r_d_min:
        raise ValueError(f"r_d_max must be >= r_d_min (m), got r_d_min={r_d_min!r}, r_d_max={r_d_max!r}")
    P = np.asarray(P, dtype=float)
    slope = (r_d_max - r_d_min) / (P_max - P_min)
    return np.clip(slope * (P - P_max) + r_d_max, r_d_min, r_d_max)


def _finite_speed(v, v_max):
    # A coincident pair (r_LoS = 0) makes Eq. 9 infinite: the capped value is what it means.
    if np.isfinite(v).all():
        return v
    return np.where(np.isnan(v), 0.0, np.where(np.isinf(v), v_max, v))


def _per_platoon(a, dtype, B):
    """``a`` as an array of shape (B,) (broadcast if needed; no copy if it already is one)."""
    if isinstance(a, np.ndarray) and a.shape == (B,) and a.dtype == dtype:
        return a
    return np.broadcast_to(np.asarray(a, dtype), (B,))


class GuidanceCommands:
    """Commands of one step: ``v``, ``omega`` (B, n) (m/s, rad/s), ``v_target`` (B,) (m/s)."""

    __slots__ = ("v", "omega", "v_target")

    def __init__(self, v: np.ndarray, omega: np.ndarray, v_target: np.ndarray) -> None:
        self.v, self.omega, self.v_target = v, omega, v_target


class Guidance:
    """Algorithm 1 over a batch of platoons.

    Parameters
    ----------
    functions : GeneratedFunctions
        From :func:`platoon.loader.load_functions`.
    lateral : {"sine", "small_angle"}
        Eq. 10 or Eq. 8.
    velocity : {"downstream", "upstream"}
        Eq. 11 or Eq. 9.
    k_target, k_attacker : float
        Gains K_T, K_A.
    v_max : float
        Speed saturation (m/s).
    accel_limit : float or None
        Largest |dv/dt| (m/s^2) of every agent, None for none (the paper).
    turn_rate_limit : float or None
        Largest |omega| (rad/s), None for none.
    """

    def __init__(self, functions: GeneratedFunctions, *, lateral: str = "sine",
                 velocity: str = "downstream", k_target: float = 2.0, k_attacker: float = 4.0,
                 v_max: float = 40.0, accel_limit: float | None = None,
                 turn_rate_limit: float | None = None) -> None:
        if lateral not in ("sine", "small_angle"):
            raise ValueError(f"lateral must be 'sine' or 'small_angle', got {lateral!r}")
        if velocity not in ("downstream", "upstream"):
            raise ValueError(f"velocity must be 'downstream' or 'upstream', got {velocity!r}")
        if not v_max > 0:
            raise ValueError(f"v_max must be > 0 (m/s), got {v_max!r}")
        suffix = "" if lateral == "sine" else "_small_angle"
        self.lateral, self.velocity = lateral, velocity
        self.k_target, self.k_attacker, self.v_max = float(k_target), float(k_attacker), float(v_max)
        self.accel_limit = accel_limit
        self.turn_rate_limit = turn_rate_limit
        self._guidance = functions["guidance" + suffix]
        self._turn_rate = functions["turn_rate" + suffix]
        self._speed_upstream = functions["speed_upstream"]
        self._gains = np.array([self.k_target, self.k_attacker])
        self._chains = {}

    @classmethod
    def from_config(cls, functions: GeneratedFunctions, guidance: GuidanceConfig,
                    limits: LimitsConfig | None = None) -> Guidance:
        """Build from :class:`platoon.config.GuidanceConfig` and ``LimitsConfig``.

        Parameters
        ----------
        functions : GeneratedFunctions
            From :func:`platoon.loader.load_functions`.
        guidance : platoon.config.GuidanceConfig
            The laws, gains and speed limit.
        limits : platoon.config.LimitsConfig, optional
            Acceleration and turn-rate limits (deg/s in the file, rad/s here); default none.

        Returns
        -------
        Guidance
        """
        accel = None if limits is None else limits.accel_mps2
        turn = None if limits is None or limits.turn_rate_dps is None else math.radians(limits.turn_rate_dps)
        return cls(functions, lateral=guidance.lateral, velocity=guidance.velocity,
                   k_target=guidance.k_target, k_attacker=guidance.k_attacker,
                   v_max=guidance.v_max_mps, accel_limit=accel, turn_rate_limit=turn)

    # ---- pieces ------------------------------------------------------------------------------

    def turn_rate(self, x_prev: np.ndarray, x_k: np.ndarray, v_k: ArrayLike) -> np.ndarray:
        """Turn rate of followers of known speed (Eq. 8/10 with Eq. 13).

        Parameters
        ----------
        x_prev, x_k : numpy.ndarray, shape (B, 4)
            Predecessor (target) and follower states.
        v_k : numpy.ndarray, shape (B,)
            Follower speed (m/s).

        Returns
        -------
        numpy.ndarray, shape (B,)
            omega (rad/s), zero where the LoS is undefined.
        """
        (om,) = self._turn_rate(x_prev, x_k, v_k[:, None], self._gains)
        return self._sanitize_omega(om[:, 0], x_prev, x_k)

    def speed_upstream(self, x_prev: np.ndarray, x_k: np.ndarray, v_k: ArrayLike,
                       r_d: ArrayLike) -> np.ndarray:
        """Predecessor speed set by its follower (Eq. 9), capped at ``v_max``.

        Parameters
        ----------
        x_prev, x_k : numpy.ndarray, shape (B, 4)
            Predecessor and follower states.
        v_k : numpy.ndarray, shape (B,)
            Follower speed (m/s).
        r_d : float or numpy.ndarray, shape (B,)
            Desired separation (m).

        Returns
        -------
        numpy.ndarray, shape (B,)
            ``v_prev = min(v_k r_d / r_LoS, v_max)`` (m/s).
        """
        B = x_k.shape[0]
        p = np.empty((B, 2))
        p[:, 0] = r_d
        p[:, 1] = self.v_max
        (vp,) = self._speed_upstream(x_prev, x_k, v_k[:, None], p)
        return _finite_speed(vp[:, 0], self.v_max)

    def follower(self, x_prev: np.ndarray, x_k: np.ndarray, v_prev: ArrayLike, r_d: ArrayLike,
                 p: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Downstream speed (Eq. 11, with v_max) and turn rate of followers.

        Parameters
        ----------
        x_prev, x_k : numpy.ndarray, shape (B, 4)
        v_prev : numpy.ndarray, shape (B,)
            Predecessor speed (m/s).
        r_d : numpy.ndarray, shape (B,)
            Desired separation (m).
        p : numpy.ndarray, shape (B, 4), optional
            The parameter block ``[r_d, k_t, k_a, v_max]`` if already built (then ``r_d`` is
            ignored).

        Returns
        -------
        v, omega : numpy.ndarray, shape (B,)
        """
        if p is None:
            p = self._params(r_d, x_k.shape[0])
        u, _ = self._guidance(x_prev, x_k, v_prev[:, None], p)
        return _finite_speed(u[:, 0], self.v_max), self._sanitize_omega(u[:, 1], x_prev, x_k)

    @staticmethod
    def _sanitize_omega(omega, x_prev, x_k):
        # Coincident agents (a collision) make the LoS undefined and Eq. 13 0/0: no turn.
        if np.isfinite(omega).all():
            return omega
        return np.where(np.isfinite(omega), omega, 0.0)

    def _params(self, r_d, B):
        p = np.empty((B, 4))
        p[:, 0] = r_d
        p[:, 1:] = (self.k_target, self.k_attacker, self.v_max)
        return p

    def _limit_speed(self, v, v_now, dt):
        if self.accel_limit is None or v_now is None:
            return v
        dv = self.accel_limit * dt
        return np.clip(v, v_now - dv, v_now + dv)

    def _chain(self, B, n):
        chain = self._chains.get((B, n))
        if chain is None:
            chain = self._chains[(B, n)] = _DownstreamChain(self, B, n)
        return chain

    # ---- one step ----------------------------------------------------------------------------

    def commands(self, x: np.ndarray, active: np.ndarray, *, r_d: ArrayLike, v_d: ArrayLike,
                 leader_target: ArrayLike, x_target: np.ndarray | None = None,
                 omega_leader: np.ndarray | None = None, override: np.ndarray | None = None,
                 v_now: np.ndarray | None = None, dt: float = 0.1) -> GuidanceCommands:
        """Commands of every agent of every platoon (Algorithm 1).

        Parameters
        ----------
        x : numpy.ndarray, shape (B, n, 4)
            States the controller sees (estimates or truth).
        active : numpy.ndarray of bool, shape (B, n)
            Real agents (a platoon's agents occupy its first slots).
        r_d : numpy.ndarray, shape (B,)
            Desired separation of each platoon (m).
        v_d : numpy.ndarray, shape (B,)
            Desired speed (m/s): the leader's (downstream) or the tail's (upstream).
        leader_target : numpy.ndarray of bool, shape (B,)
            True where the leader follows a virtual target ``x_target``; False where it is
            commanded ``omega_leader`` directly.
        x_target : numpy.ndarray, shape (B, 4), optional
            Virtual targets (agent 0).
        omega_leader : numpy.ndarray, shape (B,), optional
            Direct turn-rate commands of the leaders (rad/s).
        override : numpy.ndarray, shape (B, n), optional
            Speed commands imposed by events (m/s), NaN where the law applies.
        v_now : numpy.ndarray, shape (B, n), optional
            Current speeds (m/s), for the acceleration limit.
        dt : float
            Step (s), for the acceleration limit.

        Returns
        -------
        GuidanceCommands
            ``v``, ``omega`` (B, n); ``v_target`` (B,): the virtual target's speed (Eq. 9).
        """
        B, n, _ = x.shape
        r_d = _per_platoon(r_d, float, B)
        v_d = _per_platoon(v_d, float, B)
        leader_target = _per_platoon(leader_target, bool, B)
        if omega_leader is None:
            omega_leader = np.zeros(B)
        if x_target is None:
            x_target = x[:, 0] + np.array([1.0, 0.0, 0.0, 0.0])

        has_override = override is not None and not np.isnan(override).all()
        limited = self.accel_limit is not None and v_now is not None
        if self.velocity == "downstream" and not has_override and not limited:
            fast = self._chain(B, n).run(x, active, r_d, v_d, leader_target, x_target, omega_leader)
            if fast is not None:
                return fast
        v = np.zeros((B, n))
        omega = np.zeros((B, n))
        if override is None:
            override = np.full((B, n), np.nan)
        n_active = active.sum(axis=1)

        def finish(i, vi):
            return self._finish(i, vi, override=override if has_override else None,
                                v_now=v_now if limited else None, dt=dt)

        if self.velocity == "downstream":
            self._downstream(x, v, omega, r_d, v_d, finish)
        else:
            self._upstream(x, v, omega, r_d, v_d, n_active, finish)
        om_t = self.turn_rate(np.ascontiguousarray(x_target, dtype=float), x[:, 0], v[:, 0])
        omega[:, 0] = np.where(leader_target, om_t, omega_leader)
        v_target = self.speed_upstream(x_target, x[:, 0], v[:, 0], r_d)
        if self.turn_rate_limit is not None:
            omega = np.clip(omega, -self.turn_rate_limit, self.turn_rate_limit)
        v = np.where(active, v, 0.0)
        omega = np.where(active, omega, 0.0)
        return GuidanceCommands(v, omega, v_target)


    def _finish(self, i, vi, *, override, v_now, dt):
        """Speed (B,) of agent index ``i`` after the events' overrides and the limits (m/s)."""
        if override is not None:
            ov = override[:, i]
            vi = np.where(np.isnan(ov), vi, ov)
        if v_now is not None:
            vi = self._limit_speed(vi, v_now[:, i], dt)
        if override is not None or v_now is not None or vi.min() < 0.0 or vi.max() > self.v_max:
            vi = np.clip(vi, 0.0, self.v_max)
        return vi

    def _downstream(self, x, v, omega, r_d, v_d, finish):
        """Eq. 11 down the platoon: the leader's speed first, each follower from its predecessor."""
        B, n, _ = x.shape
        v[:, 0] = finish(0, np.minimum(v_d, self.v_max))
        p = self._params(r_d, B)
        for i in range(1, n):
            vi, om = self.follower(x[:, i - 1], x[:, i], v[:, i - 1], r_d, p)
            vf = finish(i, vi)
            if vf is not vi and not np.array_equal(vf, vi):  # an event or a limit changed it
                om = self.turn_rate(x[:, i - 1], x[:, i], vf)
            v[:, i], omega[:, i] = vf, om

    def _upstream(self, x, v, omega, r_d, v_d, n_active, finish):
        """Eq. 9 up the platoon: the tail's speed first, each predecessor from its follower."""
        B, n, _ = x.shape
        from_follower = np.zeros((B, n))
        for i in range(n - 1, -1, -1):
            tail = n_active - 1 == i
            vi = finish(i, np.where(tail, np.minimum(v_d, self.v_max), from_follower[:, i]))
            v[:, i] = vi
            if i >= 1:
                omega[:, i] = self.turn_rate(x[:, i - 1], x[:, i], vi)
                from_follower[:, i - 1] = self.speed_upstream(x[:, i - 1], x[:, i], vi, r_d)

class _DownstreamChain:
    """Algorithm 1 with the downstream law on fixed buffers: the fast path of ``commands``.

    The same generated functions, in the same order, as the general path of
    :meth:`Guidance.commands` (one ``guidance`` call per agent index, batched over the B
    platoons, then ``turn_rate`` and ``speed_upstream`` for the leaders' virtual targets), but
    bound once to preallocated buffers (:class:`platoon.loader.CallPlan`): the follower ``i``
    reads its predecessor's speed straight from the output of the call for ``i - 1``. A fleet
    (at least :data:`platoon.sensors.KERNEL_MIN_SIZE` slots) fills and reads the buffers in the
    compiled passes of :mod:`platoon.fleet_kernels` (the same numbers). The
    per-index clean-ups of the general path (non-finite speeds, speeds outside
    ``[0, v_max]``) are checked once at the end over the active slots; when any would have
    acted, :meth:`run` returns None and the general path computes the step. Valid without
    events overriding speeds and without an acceleration limit.
    """

    def __init__(self, guidance, B, n):
        self.g, self.B, self.n = guidance, B, n
        self.XT = np.zeros((n, B, 4))  # agent index first: each x[:, i] contiguous
        self.X_target = np.zeros((B, 4))
        self.U = np.zeros((n, B, 2))  # [v, omega] of each index; row 0: the leaders
        self.LOS = np.zeros((n, B, 3))
        self.P = np.empty((B, 4))
        self.P[:, 1:] = (guidance.k_target, guidance.k_attacker, guidance.v_max)
        self.P_up = np.empty((B, 2))
        self.P_up[:, 1] = guidance.v_max
        self.OM = np.zeros((B, 1))
        self.VT = np.zeros((B, 1))
        U = self.U
        from platoon.parallel import SplitPlan  # rows split between threads for large fleets

        self.plans = [
            SplitPlan(guidance._guidance, [self.XT[i - 1], self.XT[i], U[i - 1, :, 0:1], self.P],
                      [U[i], self.LOS[i]])
            for i in range(1, n)
        ]
        self.turn = SplitPlan(guidance._turn_rate, [self.X_target, self.XT[0], U[0, :, 0:1],
                                                    guidance._gains], [self.OM])
        self.up = SplitPlan(guidance._speed_upstream,
                            [self.X_target, self.XT[0], U[0, :, 0:1], self.P_up], [self.VT])

    def _fleet_rows(self, active):
        """The platoons in the chain's rows (longest first) and the plans of each index.

        Each plan covers the rows that have an agent at its index; cached for one ``active``.
        """
        cached = getattr(self, "_rows", None)
        if cached is not None and np.array_equal(cached[0], active):
            return cached[1], cached[2]
        from platoon.parallel import SplitPlan

        g, U = self.g, self.U
        n_active = np.asarray(active).sum(axis=1)
        perm = np.argsort(-n_active, kind="stable").astype(np.int64)
        plans = []
        for i in range(1, self.n):
            m = int((n_active > i).sum())
            if m:
                plans.append(SplitPlan(g._guidance, [self.XT[i - 1, :m], self.XT[i, :m], U[i - 1, :m, 0:1],
                                                     self.P[:m]], [U[i, :m], self.LOS[i, :m]]))
        self._rows = (np.array(active, bool), perm, plans)
        return perm, plans

    def _run_fleet(self, x, active, r_d, v_d, leader_target, x_target, omega_leader):
        # The chain's rows ordered by platoon length, so that each agent index evaluates only
        # the platoons with an agent there; the copies and clean-ups in compiled passes.
        from platoon.fleet_kernels import agent_major, chain_commands

        g, U, v_max = self.g, self.U, self.g.v_max
        perm, plans = self._fleet_rows(active)
        agent_major(np.ascontiguousarray(x, dtype=float), perm, self.XT)
        np.take(np.asarray(x_target, dtype=float), perm, axis=0, out=self.X_target)
        r = np.asarray(r_d, dtype=float)[perm]
        self.P[:, 0] = r
        self.P_up[:, 0] = r
        np.minimum(np.asarray(v_d, dtype=float)[perm], v_max, out=U[0, :, 0])
        for plan in plans:
            plan()
        self.turn()
        self.up()
        v, omega = np.empty((self.B, self.n)), np.empty((self.B, self.n))
        limit = np.inf if g.turn_rate_limit is None else float(g.turn_rate_limit)
        if not chain_commands(U, self.OM[:, 0], np.ascontiguousarray(leader_target),
                              np.ascontiguousarray(omega_leader, dtype=float), np.ascontiguousarray(active),
                              v_max, limit, perm, v, omega):
            return None
        v_target = np.empty(self.B)
        v_target[perm] = self.VT[:, 0]
        return GuidanceCommands(v, omega, _finite_speed(v_target, v_max))

    def run(self, x, active, r_d, v_d, leader_target, x_target, omega_leader):
        g = self.g
        v_max = g.v_max
        XT, U = self.XT, self.U
        if self.B * self.n >= KERNEL_MIN_SIZE:
            return self._run_fleet(x, active, r_d, v_d, leader_target, x_target, omega_leader)
        np.copyto(XT, x.transpose(1, 0, 2))
        np.copyto(self.X_target, x_target)
        self.P[:, 0] = r_d
        self.P_up[:, 0] = r_d
        np.minimum(v_d, v_max, out=U[0, :, 0])
        for plan in self.plans:
            plan()
        v = np.where(active, U[:, :, 0].T, 0.0)
        if not (v.min() >= 0.0 and v.max() <= v_max):  # NaN fails both comparisons
            return None
        self.turn()
        self.up()
        omega = U[:, :, 1].T.copy()
        omega[:, 0] = np.where(leader_target, g._sanitize_omega(self.OM[:, 0], None, None), omega_leader)
        if g.turn_rate_limit is not None:
            omega = np.clip(omega, -g.turn_rate_limit, g.turn_rate_limit)
        omega = np.where(active, omega, 0.0)
        if not np.isfinite(omega).all():
            return None
        v_target = _finite_speed(self.VT[:, 0].copy(), v_max)
        return GuidanceCommands(v, omega, v_target)
