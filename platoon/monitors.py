"""Monitors that watch a simulation while it runs: separation and conformance (SPEC 7).

Separation between agents of different platoons, and conformance to the airspace structure.

A monitor has ``step(t, x_true, active)``, called by :func:`platoon.simulate.simulate` every
simulation step with the true states ``x_true (B, n, 4)`` and the mask of active agent slots
``active (B, n)``, and ``report() -> dict`` (JSON-serializable). Events are merged into
*intervals*: a condition that holds over consecutive steps is one event with its start and end
time and its worst value, not one event per step.

Agents are named ``(platoon, index)``: by default the platoon of slot ``(b, i)`` is ``b`` and its
index is ``i`` (one platoon per estimator row); pass ``platoon_of`` / ``index_of`` arrays when the
rows hold something else (a fleet-wide estimator, ``B = 1``).
"""
from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from platoon.airspace import CHECKS, ConformanceCheck, ZoneArrays
from platoon.sensors import KERNEL_MIN_SIZE

if TYPE_CHECKING:
    from platoon.config import ScenarioConfig

__all__ = ["IntervalTracker", "SeparationMonitor", "ConformanceMonitor", "monitors_for"]


class IntervalTracker:
    """Merge per-step events into intervals.

    At each step, :meth:`update` receives the keys of the events that hold at that step and a
    value for each; an interval opens when a key appears, is extended while it holds at every
    following step, and closes at the last time it held when it stops holding. The worst
    (``mode="max"`` or ``"min"``) value over the interval is kept.

    Parameters
    ----------
    mode : str
        ``"max"`` or ``"min"``: which value of the interval is reported as the worst.

    Examples
    --------
    A separation of 5 m then 3 m over two steps, then none: one interval, worst 3 m.

    >>> tr = IntervalTracker("min")
    >>> for t, keys, values in [(0.0, ["a"], [5.0]), (0.1, ["a"], [3.0]), (0.2, [], [])]:
    ...     tr.update(t, keys, values)
    >>> tr.intervals()
    [('a', 0.0, 0.1, 3.0)]
    """

    def __init__(self, mode: str = "max") -> None:
        if mode not in ("max", "min"):
            raise ValueError(f"mode must be 'max' or 'min', got {mode!r}")
        self.mode = mode
        self.open: dict = {}
        self.closed: list = []
        self.last_t = None

    def update(self, t: float, keys: Sequence[Hashable], values: Sequence[float]) -> None:
        """Record the events holding at time ``t``.

        Parameters
        ----------
        t : float
            Time (s), increasing from call to call.
        keys : sequence of hashable
            Event keys holding now, shape (e,).
        values : sequence of float
            Value of each event now, shape (e,).
        """
        t = float(t)
        better = max if self.mode == "max" else min
        now = {}
        for k, v in zip(keys, values):
            v = float(v)
            if k in now:
                now[k] = better(now[k], v)
            else:
                now[k] = v
        for k in list(self.open):
            if k not in now:
                self.closed.append((k,) + self.open.pop(k))
        for k, v in now.items():
            if k in self.open:
                start, _, worst = self.open[k]
                self.open[k] = (start, t, better(worst, v))
            else:
                self.open[k] = (t, t, v)
        self.last_t = t

    def intervals(self) -> list[tuple[Hashable, float, float, float]]:
        """All intervals so far, closed and still open, sorted by start time.

        Returns
        -------
        list of tuple
            ``(key, start_s, end_s, worst_value)``.
        """
        rows = self.closed + [(k,) + v for k, v in self.open.items()]
        return sorted(rows, key=lambda r: (r[1], str(r[0])))


def _slot_names(shape, platoon_of, index_of):
    b, n = shape
    if platoon_of is None:
        platoon_of = np.repeat(np.arange(b)[:, None], n, axis=1)
    if index_of is None:
        index_of = np.repeat(np.arange(n)[None, :], b, axis=0)
    platoon_of = np.asarray(platoon_of, dtype=int)
    index_of = np.asarray(index_of, dtype=int)
    if platoon_of.shape != (b, n) or index_of.shape != (b, n):
        raise ValueError(
            f"platoon_of and index_of must have the shape of active {(b, n)}, got "
            f"{platoon_of.shape} and {index_of.shape}"
        )
    return platoon_of, index_of


_R45 = 0.5 ** 0.5
#: Horizontal coordinates of the broad phase: the plane in two frames (the second rotated by
#: 45 degrees, so that platoons flying diagonally get tight boxes too).
_FRAMES = np.array([[1.0, 0.0, _R45, -_R45],
                    [0.0, 1.0, _R45, _R45]])


class SeparationMonitor:
    """Loss of separation between agents of different platoons (SPEC section 7, Lowry 2018).

    A loss is a pair of agents of *different* platoons closer than ``lateral_m`` horizontally
    *and* closer than ``vertical_m`` vertically. Candidate pairs come from a k-d tree over the
    horizontal positions (``cKDTree.query_pairs`` with ``r = lateral_m``; for a fleet of at
    least :data:`platoon.sensors.KERNEL_MIN_SIZE` agents a grid of ``lateral_m`` cells in a
    compiled pass), then the vertical filter: the cost grows with the number of close pairs,
    never with the square of the number of agents.

    Parameters
    ----------
    lateral_m : float
        Lateral separation minimum (m), 50 m in Lowry's fundamentals.
    vertical_m : float
        Vertical separation minimum (m), 150 m.
    platoon_of, index_of : array_like of int, shape (B, n), optional
        Platoon and agent index of each state slot; default: row ``b`` is platoon ``b``, slot
        ``i`` is agent ``i``. Fixed at the first :meth:`step` if not given.
    every : int
        Check every ``every``-th step only (1: every step).
    """

    def __init__(self, lateral_m: float = 50.0, vertical_m: float = 150.0, *,
                 platoon_of: ArrayLike | None = None, index_of: ArrayLike | None = None,
                 every: int = 1) -> None:
        for name, v in (("lateral_m", lateral_m), ("vertical_m", vertical_m)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ValueError(f"{name} must be a positive number of metres, got {v!r}")
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.lateral_m = float(lateral_m)
        self.vertical_m = float(vertical_m)
        self.every = every
        self._platoon_of = platoon_of
        self._index_of = index_of
        self._names = None
        self._tracker = IntervalTracker("min")
        self._count = 0
        self._checks = 0
        self.min_lateral_m = np.inf  # closest horizontal approach among vertical conflicts

    def step(self, t: float, x_true: ArrayLike, active: ArrayLike) -> None:
        """Check the separation at one time.

        Parameters
        ----------
        t : float
            Time (s).
        x_true : array_like, shape (B, n, 4)
            True states ``[px, py, pz, psi]`` (m, m, m, rad).
        active : array_like of bool, shape (B, n)
            Which slots hold an agent.
        """
        self._count += 1
        if (self._count - 1) % self.every:
            return
        x = np.asarray(x_true)
        active = np.asarray(active, dtype=bool)
        if self._names is None:
            self._names = _slot_names(active.shape, self._platoon_of, self._index_of)
        platoon_of, index_of = self._names
        self._checks += 1
        sel = self._selection(active, platoon_of, index_of)
        p = x[active]
        group, idx = sel["group"], sel["index"]
        keys, values = [], []
        if len(p) > 1:
            pairs = self._cached_candidates(p, sel)
            if pairs is None and len(p) >= KERNEL_MIN_SIZE:  # a fleet: a grid, in a compiled pass
                pairs = self._grid_candidates(p, group)
            elif pairs is None:  # many close platoons: the k-d tree over all agents
                pairs = cKDTree(p[:, :2]).query_pairs(self.lateral_m, output_type="ndarray")
                pairs = (pairs[:, 0], pairs[:, 1])
            if len(pairs[0]):
                i, j = pairs
                lat = np.hypot(p[i, 0] - p[j, 0], p[i, 1] - p[j, 1])
                vert = np.abs(p[i, 2] - p[j, 2])
                loss = (group[i] != group[j]) & (lat < self.lateral_m) & (vert < self.vertical_m)
                if loss.any():
                    i, j, lat = i[loss], j[loss], lat[loss]
                    self.min_lateral_m = min(self.min_lateral_m, float(lat.min()))
                    a = list(zip(group[i].tolist(), idx[i].tolist()))
                    b = list(zip(group[j].tolist(), idx[j].tolist()))
                    keys = [tuple(sorted(pair)) for pair in zip(a, b)]
                    values = lat.tolist()
        self._tracker.update(t, keys, values)

    def _grid_candidates(self, p, group):
        """Pairs of different platoons within ``lateral_m`` and under ``vertical_m``: a grid.

        Cells a little wider than ``lateral_m`` (the slack of :meth:`_candidates`), so that
        every pair closer than it is in neighbouring cells; the vertical test and the platoons
        are the caller's, exactly. A superset of the losses, as the k-d tree's pairs are.
        """
        from platoon.fleet_kernels import grid_cells, grid_pairs

        q = np.ascontiguousarray(p[:, :3], dtype=float)
        with np.errstate(invalid="ignore"):
            scale = float(np.nanmax(np.abs(q[:, :2]))) if np.isfinite(q[:, :2]).any() else 0.0
        cell = self.lateral_m * (1.0 + 1e-9) + 1e-9 * (1.0 + scale)
        keys, width = grid_cells(q, cell)
        order = np.argsort(keys)
        return grid_pairs(q, np.ascontiguousarray(group, dtype=np.int64), order, keys[order], width, cell,
                          self.vertical_m)

    def _selection(self, active, platoon_of, index_of):
        """Platoon and index of the active agents, and their grouping by platoon (cached)."""
        sel = getattr(self, "_sel", None)
        if sel is not None and np.array_equal(sel["active"], active):
            return sel
        group = platoon_of[active]
        order = np.argsort(group, kind="stable")
        g_sorted = group[order]
        starts = np.flatnonzero(np.r_[True, g_sorted[1:] != g_sorted[:-1]]) if group.size else np.zeros(0, int)
        G = starts.size
        ends = np.r_[starts[1:], group.size].astype(int)
        small = G <= self._MAX_BOX_GROUPS  # the broad phase's (G, G) tables only when used
        sel = {"active": active.copy(), "group": group, "index": index_of[active], "order": order,
               "starts": starts, "sizes": ends - starts,
               "members": [order[a:b] for a, b in zip(starts, ends)] if small else None,
               "upper": np.triu(np.ones((G, G), dtype=bool), 1) if small else None, "pairs": {}}
        self._sel = sel
        return sel

    #: Broad phase only up to this many platoons (G^2 box pairs) ...
    _MAX_BOX_GROUPS = 64
    #: ... and while the agent pairs of the close platoons number at most this many times
    #: the agents; beyond, the k-d tree over all agents.
    _MAX_PAIRS_PER_AGENT = 4

    #: Margin (m) by which the broad phase widens the lateral minimum, so that its candidate
    #: pairs stay a superset of the losses until some agent has moved a quarter of it.
    _MARGIN_M = 100.0

    def _cached_candidates(self, p, sel):
        """Candidate pairs of the broad phase, recomputed only when agents have moved enough.

        The candidates are found with the lateral minimum widened by :attr:`_MARGIN_M` (the
        vertical one is not widened). A horizontal coordinate change of at most ``d`` per
        agent moves every box bound by at most ``d`` (``sqrt(2) d`` in the rotated frame), so
        horizontal box gaps shrink by at most ``4 d``: while ``4 d <= margin`` and no agent
        has changed altitude since the candidates were found, every pair that could be in
        loss is still among them (a Verlet list; in the simulation altitudes are constant,
        Eq. 4). Exact distances of the candidates are checked every step by the caller.
        """
        cache = sel.get("verlet")
        if cache is not None:
            p_ref, pairs = cache
            d = np.abs(p[:, :3] - p_ref)
            if d[:, :2].max() * 4.0 <= self._MARGIN_M and d[:, 2].max() == 0.0:  # NaN: recompute
                return pairs
        pairs = self._candidates(p, sel, self._MARGIN_M)
        sel["verlet"] = None if pairs is None else (p[:, :3].copy(), pairs)
        return pairs

    def _candidates(self, p, sel, margin=0.0):
        """Broad phase over platoon bounding boxes: candidate pairs ``(i, j)`` or None.

        A loss needs two agents of different platoons closer than ``lateral_m`` horizontally
        and ``vertical_m`` vertically; the gaps between their platoons' bounding boxes (in x-y
        and in x-y rotated by 45 degrees, and in z) are lower bounds of those distances. The
        horizontal test has a slack of 1e-9 relative to the coordinates (rounding of squares
        and of the rotation can only add candidates, never lose one) plus ``margin`` (m); the
        vertical one is exact as is (a box gap is a difference of two coordinates, rounded
        monotonically, so it never exceeds the rounded distance of two agents). Returns every
        agent pair of every two platoons whose boxes are that close (often none: no pair
        search at all), or None when there are too many platoons or candidates for this to
        pay (then the caller uses the k-d tree).
        """
        starts = sel["starts"]
        G = starts.size
        empty = (np.zeros(0, np.intp), np.zeros(0, np.intp))
        if G < 2:
            return empty
        if G > self._MAX_BOX_GROUPS:
            return None
        ps = p[sel["order"]]
        c = np.empty((len(ps), 5))
        np.matmul(ps[:, :2], _FRAMES, out=c[:, :4])  # x, y, x and y rotated by 45 deg
        c[:, 4] = ps[:, 2]
        lo = np.minimum.reduceat(c, starts, axis=0)
        hi = np.maximum.reduceat(c, starts, axis=0)
        gap = np.maximum(lo[None, :, :] - hi[:, None, :], lo[:, None, :] - hi[None, :, :])
        np.maximum(gap, 0.0, out=gap)
        g2 = gap[..., :4] ** 2
        slack = 1e-9 * (1.0 + float(np.abs(c[:, :4]).max()))
        lat2 = (self.lateral_m * (1.0 + 1e-9) + slack + margin) ** 2
        close = ((g2[..., 0] + g2[..., 1] <= lat2) & (g2[..., 2] + g2[..., 3] <= lat2)
                 & (gap[..., 4] < self.vertical_m) & sel["upper"])
        if not close.any():
            return empty
        gi, gj = np.nonzero(close)
        sizes = sel["sizes"]
        if int((sizes[gi] * sizes[gj]).sum()) > self._MAX_PAIRS_PER_AGENT * len(p):
            return None
        cache = sel["pairs"]
        parts = []
        for a, b in zip(gi.tolist(), gj.tolist()):
            ij = cache.get((a, b))
            if ij is None:
                m = sel["members"]
                ij = cache[(a, b)] = (np.repeat(m[a], sizes[b]), np.tile(m[b], sizes[a]))
            parts.append(ij)
        if len(parts) == 1:
            return parts[0]
        return np.concatenate([q[0] for q in parts]), np.concatenate([q[1] for q in parts])

    def report(self) -> dict:
        """Losses of separation, one per interval.

        Returns
        -------
        dict
            ``lateral_m``, ``vertical_m``, ``losses`` (number of intervals), ``checks`` (steps
            checked), ``events``: list of ``{start_s, end_s, agent_a: [platoon, index],
            agent_b: [platoon, index], min_lateral_m}``.
        """
        events = [
            {"start_s": s, "end_s": e, "agent_a": list(k[0]), "agent_b": list(k[1]),
             "min_lateral_m": v}
            for k, s, e, v in self._tracker.intervals()
        ]
        return {
            "monitor": "separation",
            "lateral_m": self.lateral_m,
            "vertical_m": self.vertical_m,
            "checks": self._checks,
            "losses": len(events),
            "events": events,
        }


class ConformanceMonitor:
    """Airspace conformance of every agent (see :func:`platoon.airspace.conformance`).

    Reports, merged into intervals per agent and check: a heading outside the layer's range,
    flying a ring or radial the wrong way, leaving the zone (ring width, radial width or
    extent), leaving the assigned altitude.

    Parameters
    ----------
    zones : ZoneArrays
        Per-platoon zone parameters (from the airspace's ``zone_arrays(assignments)``).
    platoon_of, index_of : array_like of int, shape (B, n), optional
        As for :class:`SeparationMonitor`.
    grace_s : float
        Events are not recorded before this time (s): the followers' initial transient.
    every : int
        Check every ``every``-th step only.
    """

    def __init__(self, zones: ZoneArrays, *, platoon_of: ArrayLike | None = None,
                 index_of: ArrayLike | None = None, grace_s: float = 0.0,
                 every: int = 1) -> None:
        if not isinstance(zones, ZoneArrays):
            raise TypeError(f"zones must be a ZoneArrays, got {type(zones).__name__}")
        if isinstance(grace_s, bool) or not isinstance(grace_s, (int, float)) or grace_s < 0:
            raise ValueError(f"grace_s must be a number of seconds >= 0, got {grace_s!r}")
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.zones = zones
        self.grace_s = float(grace_s)
        self.every = every
        self._platoon_of = platoon_of
        self._index_of = index_of
        self._names = None
        self._tracker = IntervalTracker("max")
        self._count = 0
        self._checks = 0

    def step(self, t: float, x_true: ArrayLike, active: ArrayLike) -> None:
        """Check conformance at one time.

        Parameters
        ----------
        t : float
            Time (s).
        x_true : array_like, shape (B, n, 4)
            True states (m, m, m, rad).
        active : array_like of bool, shape (B, n)
            Which slots hold an agent.
        """
        self._count += 1
        if (self._count - 1) % self.every or t < self.grace_s:
            return
        x = np.asarray(x_true)
        active = np.asarray(active, dtype=bool)
        if self._names is None:
            platoon_of, index_of = _slot_names(active.shape, self._platoon_of, self._index_of)
            if platoon_of[active].size and platoon_of[active].max() >= len(self.zones.kind):
                raise ValueError(
                    f"platoon index {platoon_of[active].max()} has no zone: zones describe "
                    f"{len(self.zones.kind)} platoons"
                )
            self._names = (platoon_of, index_of)
        platoon_of, index_of = self._names
        self._checks += 1
        prep = getattr(self, "_prep", None)
        if prep is None or not np.array_equal(prep[0], active):
            group = platoon_of[active]
            prep = self._prep = (active.copy(), group, index_of[active], ConformanceCheck(self.zones, group))
        _, group, idx, check = prep
        res = check(x[active])
        keys, values = [], []
        for name, (bad, val) in res.items():
            if bad.any():
                keys += [(int(g), int(i), name) for g, i in zip(group[bad], idx[bad])]
                values += val[bad].tolist()
        self._tracker.update(t, keys, values)

    def report(self) -> dict:
        """Conformance events, one per interval, and counts per platoon.

        Returns
        -------
        dict
            ``violations`` (number of intervals), ``checks``, ``by_platoon`` (platoon ->
            count), ``events``: list of ``{start_s, end_s, platoon, agent, zone, check,
            worst, unit}``.
        """
        events = []
        by_platoon: dict = {}
        for (g, i, name), s, e, v in self._tracker.intervals():
            events.append({
                "start_s": s, "end_s": e, "platoon": g, "agent": i,
                "zone": self.zones.names[g] if g < len(self.zones.names) else "",
                "check": name, "worst": v, "unit": CHECKS[name],
            })
            by_platoon[str(g)] = by_platoon.get(str(g), 0) + 1
        return {
            "monitor": "conformance",
            "checks": self._checks,
            "violations": len(events),
            "by_platoon": by_platoon,
            "events": events,
        }


def monitors_for(config: ScenarioConfig, *, grace_s: float = 30.0,
                 every: int = 1) -> tuple[SeparationMonitor | ConformanceMonitor, ...]:
    """The monitors of a scenario: separation always, conformance when it has an airspace.

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
        The scenario; its parsed ``airspace`` (a :class:`platoon.config.AirspaceSpec`, if
        any) gives the zones of its platoons.
    grace_s : float
        Conformance events before this time (s) are not recorded (the followers' initial
        transient onto the path).
    every : int
        Check every ``every``-th simulation step.

    Returns
    -------
    tuple
        ``(SeparationMonitor,)`` or ``(SeparationMonitor, ConformanceMonitor)``, to pass as
        ``simulate(config, monitors=...)``.
    """
    sep = SeparationMonitor(every=every)
    airspace = getattr(config, "airspace", None)
    if airspace is None:
        return (sep,)
    return sep, ConformanceMonitor(airspace.zone_arrays(), grace_s=grace_s, every=every)
