"""A fleet sharded by region over Dask workers (``platoon simulate NAME --workers N``).

The platoons are split into ``K`` shards of about equal agent counts by the position of their
leaders at the start (west to east): a shard is a region. Each shard is a
:class:`platoon.simulate.Simulation` of its platoons held by a Dask actor on a worker, with its
own separation and conformance monitors (pairs inside the shard). Every monitor interval the
client advances all shards by the interval, collects each shard's bounding box, and asks every
shard for its agents inside another shard's box widened by the lateral minimum: only those
border agents cross the network, and the client checks their cross-shard pairs (a k-d tree) for
loss of separation. The noise is keyed by platoon (``random_streams = "platoon"``, required), so
every platoon draws the numbers it draws unsharded and the merged summary equals the unsharded
run's apart from wall times: exactly in the small every-step case tested, to rounding in
general (about 1e-9 relative after a few seconds: the filters' batched linear algebra sums in
an order that depends on the batch, and the estimate feeds back into the flight). ``estimator.scope = "fleet"``
(one filter over all platoons) cannot be sharded and is refused.
"""
from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

__all__ = ["shard_platoons", "check_sharding", "simulate_sharded", "ShardActor", "connect"]


def check_sharding(config, workers) -> None:
    """Refuse a configuration that cannot be sharded, before any work.

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
    workers : int
        Number of shards (>= 1).

    Raises
    ------
    ValueError
        One line saying what is wrong and what to do.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    if config.estimator.scope == "fleet":
        raise ValueError('estimator.scope = "fleet" is one filter over all platoons and cannot be '
                         'sharded over workers: use estimator.scope = "platoon" or run without '
                         "--workers/--scheduler")
    if config.random_streams != "platoon":
        raise ValueError('a sharded run needs random_streams = "platoon" (noise keyed by platoon, '
                         'so that sharded equals unsharded): add --set random_streams=platoon')
    if workers > config.n_platoons:
        raise ValueError(f"--workers {workers} is more than the {config.n_platoons} platoons to shard")


def connect(*, workers=None, scheduler=None):
    """A Dask client: a local cluster of ``workers`` processes, or the scheduler at an address.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (one Dask thread each; their compiled kernels share the cores:
        ``PLATOON_KERNEL_THREADS`` = cores // workers unless set).
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``).

    Returns
    -------
    distributed.Client

    Raises
    ------
    ValueError
        If the scheduler cannot be reached (one line).
    """
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="5s")
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there "
                             f"({type(exc).__name__}: {exc})".splitlines()[0]) from None
    # Each worker's compiled kernels get its share of the cores (platoon.kernels.threads
    # defaults to all of them), unless the user set the count.
    from platoon.parallel import cores

    env = {} if os.environ.get("PLATOON_KERNEL_THREADS", "").strip() else {
        "PLATOON_KERNEL_THREADS": str(max(1, cores() // workers))}
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0", env=env)  # any free port: never a clash
    return Client(cluster)


def shard_platoons(config, shards: int) -> list:
    """Split the platoons into ``shards`` regions of about equal agent counts.

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
    shards : int

    Returns
    -------
    list of numpy.ndarray of int
        Global platoon indices of each shard, sorted.
    """
    from platoon.simulate import initial_states

    x, active, _ = initial_states(config)
    order = np.lexsort((x[:, 0, 1], x[:, 0, 0]))  # leaders west to east (then south to north)
    agents = active.sum(axis=1)[order]
    edges = np.searchsorted(np.cumsum(agents), np.arange(1, shards) * agents.sum() / shards)
    return [np.sort(part) for part in np.split(order, edges)]


def _resolved(config):
    """The config with its recording and monitor intervals fixed from the whole fleet's size.

    A shard must not pick another ``"auto"`` interval from its own, smaller size.
    """
    dt = config.dt_s
    rec = dataclasses.replace(config.recording, interval_s=config.recording_every * dt,
                              monitor_interval_s=config.monitor_every * dt,
                              chunk_s=config.chunk_records * config.recording_every * dt,
                              stream=config.streamed)
    return dataclasses.replace(config, recording=rec)


class ShardActor:
    """One shard's simulation on a worker (a Dask actor).

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
        The whole fleet's scenario (intervals resolved).
    ids : numpy.ndarray of int
        Global indices of the shard's platoons.
    seed : int
    stream_to : str, optional
        Folder of the shard's chunk files (created).
    """

    def __init__(self, config, ids, seed, stream_to=None):
        from platoon.loader import load_functions
        from platoon.monitors import ConformanceMonitor, SeparationMonitor
        from platoon.simulate import Simulation

        ids = np.asarray(ids, np.int64)
        sub = dataclasses.replace(config, platoons=tuple(config.platoons[i] for i in ids), airspace=None)
        n = sub.max_agents
        platoon_of = np.repeat(ids[:, None], n, axis=1)
        monitors = [SeparationMonitor(platoon_of=platoon_of)]
        if config.airspace is not None:
            monitors.append(ConformanceMonitor(config.airspace.zone_arrays(), platoon_of=platoon_of,
                                               grace_s=30.0))
        if stream_to is not None:
            Path(stream_to).mkdir(parents=True, exist_ok=True)
        self.ids = ids
        self.monitors = monitors
        self.sim = Simulation(sub, seed=seed, monitors=tuple(monitors), functions=load_functions(),
                              stream_to=stream_to, platoon_ids=ids)
        self.lateral_m = monitors[0].lateral_m

    def advance(self, steps: int):
        """Run ``steps`` steps.

        Parameters
        ----------
        steps : int
            Simulation steps.

        Returns
        -------
        list of float
            Bounding box ``[xmin, xmax, ymin, ymax]`` of the shard's agents (m).
        """
        for _ in range(int(steps)):
            self.sim.step()
        p = self.sim.x[self.sim.active]
        return [float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())]

    def border(self, boxes):
        """Agents inside any of ``boxes`` widened by the lateral minimum.

        Parameters
        ----------
        boxes : list of sequence of float
            Other shards' boxes ``[xmin, xmax, ymin, ymax]`` (m).

        Returns
        -------
        tuple
            ``(positions (k, 3) m, platoon (k,), index (k,))``, global platoon indices.
        """
        sim = self.sim
        bb, ii = np.nonzero(sim.active)
        p = sim.x[bb, ii, :3]
        near = np.zeros(len(p), bool)
        d = self.lateral_m
        for x0, x1, y0, y1 in boxes:
            near |= (p[:, 0] >= x0 - d) & (p[:, 0] <= x1 + d) & (p[:, 1] >= y0 - d) & (p[:, 1] <= y1 + d)
        return p[near], self.ids[bb[near]], ii[near]

    def finish(self):
        """Complete the shard; returns its summary parts with global platoon indices."""
        sim = self.sim
        rec, collisions = sim.finish()
        for c in collisions:
            c["platoon"] = int(self.ids[c["platoon"]])
        rc = sim.recorder
        acc = rc.acc if rec is None else None
        if acc is None:  # an in-memory, every-step shard: summarize its records at once
            from platoon.results import SimulationResult

            res = SimulationResult.from_records(sim.config, rec, seed=0, paths=sim.paths, active=sim.active,
                                                collisions=collisions, wall_time_s=1.0, monitors=[],
                                                functions_key="")
            from platoon.results import SummaryAccumulator

            acc = SummaryAccumulator(sim.active)
            acc.add(res.dataset)
        import resource

        # Peak resident memory of this worker process (ru_maxrss is in KiB on Linux).
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 2**30
        return {"acc": acc, "ids": self.ids, "collisions": collisions,
                "reports": [m.report() for m in self.monitors], "attrs": getattr(rc, "attrs", None),
                "peak_rss_gib": float(peak), "chunks": int(getattr(rc, "n_chunks", 0)),
                "samples": len(getattr(rc, "steps", ()))}


def _merge_accumulators(parts, active):
    from platoon.results import SummaryAccumulator

    acc = SummaryAccumulator(active)
    pos = {(int(b), int(i)): k for k, (b, i) in enumerate(zip(acc.bb, acc.ii))}
    for part in parts:
        a, ids = part["acc"], part["ids"]
        k = np.array([pos[(int(ids[b]), int(i))] for b, i in zip(a.bb, a.ii)], dtype=np.intp)
        acc.sq[:, k] = a.sq
        acc.cnt[:, k] = a.cnt
        acc.nees[k] = a.nees
        acc.nees_cnt[k] = a.nees_cnt
        acc.max_var[:, k] = a.max_var
        acc.min_sep = min(acc.min_sep, a.min_sep)
        acc.nis += a.nis
        acc.nis_cnt += a.nis_cnt
        acc.dof += a.dof
        acc.dof_cnt += a.dof_cnt
        for kind, v in a.gated.items():
            acc.gated[kind] = acc.gated.get(kind, 0) + v
    return acc


def _merge_reports(parts, cross_events, checks):
    """The monitors' reports of the shards merged, with the cross-shard losses."""
    seps = [p["reports"][0] for p in parts]
    events = sorted([e for r in seps for e in r["events"]] + cross_events,
                    key=lambda e: (e["start_s"], str((tuple(e["agent_a"]), tuple(e["agent_b"])))))
    sep = dict(seps[0], checks=checks, losses=len(events), events=events)
    for key in ("min_lateral_m",):
        if key in sep:
            sep[key] = min(r[key] for r in seps)
    out = [{"monitor": "SeparationMonitor", "report": sep}]
    if len(parts[0]["reports"]) > 1:
        confs = [p["reports"][1] for p in parts]
        ev = sorted([e for r in confs for e in r["events"]],
                    key=lambda e: (e["start_s"], e["platoon"], e["agent"], e["check"]))
        by = {}
        for r in confs:
            for k, v in r["by_platoon"].items():
                by[k] = by.get(k, 0) + v
        out.append({"monitor": "ConformanceMonitor",
                    "report": dict(confs[0], violations=len(ev), by_platoon=by, events=ev)})
    return out


def simulate_sharded(config, client, *, workers: int, seed=None, stream_to=None) -> dict:
    """Run ``config`` sharded by region over ``workers`` Dask actors; returns the summary.

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
        The fleet (``random_streams = "platoon"``, ``estimator.scope = "platoon"``).
    client : distributed.Client
    workers : int
        Number of shards.
    seed : int, optional
        Default ``config.seed``.
    stream_to : str or pathlib.Path, optional
        Folder: shard ``k`` streams its chunks into ``shard-kk/``.

    Returns
    -------
    dict
        The summary (:meth:`platoon.results.SummaryAccumulator.summary`) with the merged
        monitors' reports and ``sharding`` (shards, platoons and agents per shard, border
        agents exchanged).
    """
    from scipy.spatial import cKDTree

    from platoon.loader import load_functions
    from platoon.monitors import IntervalTracker
    from platoon.results import collision_order, run_attrs
    from platoon.simulate import initial_states

    check_sharding(config, workers)
    seed = config.seed if seed is None else int(seed)
    wall0 = time.perf_counter()
    cfg = _resolved(config)
    parts_ids = shard_platoons(cfg, workers)
    actors = []
    # The fleet's scenario (tens of MB for 10^5 platoons) goes to the workers once, as data,
    # instead of inside every actor's task graph.
    cfg_data = client.scatter(cfg, broadcast=True)
    for k, ids in enumerate(parts_ids):
        folder = None if stream_to is None else str(Path(stream_to) / f"shard-{k:02d}")
        actors.append(client.submit(ShardActor, cfg_data, ids, seed, folder, actor=True, pure=False))
    actors = [a.result() for a in actors]
    every = cfg.monitor_every
    T = cfg.n_steps
    tracker = IntervalTracker("min")
    lateral, vertical = 50.0, 150.0
    exchanged = 0
    checks = 0
    done = 0
    while done < T:
        steps = min(every - done % every, T - done)
        boxes = [f.result() for f in [a.advance(steps) for a in actors]]
        done += steps
        if done % every:
            continue
        checks += 1
        borders = []
        for k, a in enumerate(actors):
            others = [b for j, b in enumerate(boxes) if j != k]
            borders.append(a.border(others))
        borders = [f.result() for f in borders]
        keys, values = [], []
        pos = [b[0] for b in borders]
        if sum(len(p) for p in pos) > 1:
            p = np.concatenate(pos)
            shard = np.concatenate([np.full(len(b[0]), k) for k, b in enumerate(borders)])
            plat = np.concatenate([b[1] for b in borders])
            idx = np.concatenate([b[2] for b in borders])
            exchanged += len(p)
            pairs = cKDTree(p[:, :2]).query_pairs(lateral, output_type="ndarray")
            if len(pairs):
                i, j = pairs[:, 0], pairs[:, 1]
                lat = np.hypot(p[i, 0] - p[j, 0], p[i, 1] - p[j, 1])
                loss = (shard[i] != shard[j]) & (lat < lateral) & (np.abs(p[i, 2] - p[j, 2]) < vertical)
                for a_, b_, v in zip(i[loss], j[loss], lat[loss]):
                    keys.append(tuple(sorted([(int(plat[a_]), int(idx[a_])), (int(plat[b_]), int(idx[b_]))])))
                    values.append(float(v))
        tracker.update(done * cfg.dt_s, keys, values)
    parts = [f.result() for f in [a.finish() for a in actors]]
    cross = [{"start_s": s, "end_s": e, "agent_a": list(k[0]), "agent_b": list(k[1]), "min_lateral_m": v}
             for k, s, e, v in tracker.intervals()]
    _, active, _ = initial_states(cfg)
    acc = _merge_accumulators(parts, active)
    collisions = sorted([c for p in parts for c in p["collisions"]],
                        key=collision_order)
    attrs = run_attrs(cfg, seed=seed, functions_key=str(getattr(load_functions(), "key", "")))
    wall = time.perf_counter() - wall0
    summary = acc.summary(attrs, collisions=collisions, wall_time_s=wall,
                          monitors=_merge_reports(parts, cross, checks))
    summary["sharding"] = {
        "shards": len(parts_ids), "platoons": [int(len(ids)) for ids in parts_ids],
        "agents": [int(sum(cfg.platoons[i].agents for i in ids)) for ids in parts_ids],
        "border_agents_exchanged": int(exchanged), "monitor_interval_s": every * cfg.dt_s,
        "peak_rss_gib": [round(p["peak_rss_gib"], 3) for p in parts],
    }
    if stream_to is not None:  # as the unsharded run's, with one chunk folder per shard
        summary["recording"] = {"interval_s": cfg.recording_every * cfg.dt_s,
                                "chunks": [p["chunks"] for p in parts], "samples": parts[0]["samples"],
                                "folder": str(stream_to)}
    return summary
