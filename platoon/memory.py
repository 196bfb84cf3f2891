"""How much memory a run needs, against what the machine has: refused before any work.

A run's memory is dominated by two terms (:func:`estimate_memory`):

* the estimator: ``B_e`` filters of ``N = 4 n_e`` states each hold the covariance ``P (B_e, N, N)``
  in doubles, and the prediction and update keep about as many work arrays of the same size
  (``A P`` blocks, ``S``, the information matrix): ``ESTIMATOR_COPIES * B_e * N**2 * 8`` bytes,
  with ``B_e, n_e = B, n`` per platoon and ``1, B n`` for ``estimator.scope = "fleet"``;
* the recording: every recorded sample (every ``recording.interval_s``) keeps the true and
  estimated states, commands and covariance entries of every agent slot, and the result
  derives as many again (variances, NEES, separations, path errors):
  ``DOUBLES_PER_AGENT_STEP * samples * B * n * 8`` bytes, with ``samples`` those of the whole
  run, or of one chunk when the run streams to disk (``recording.stream``),

plus ``PAIR_BYTES * B * n**2`` for the agent pairs (collisions, radar pairs in range) and a
fixed ``BASELINE_BYTES`` for the interpreter and libraries. :func:`check_memory` compares the
total with :func:`available_memory` (``MemAvailable`` of ``/proc/meminfo``, capped by a cgroup
limit) and raises :class:`InsufficientMemoryError` (a ``ValueError``: one line, exit status 2)
with the estimate and the way out. The estimate is deliberately a round model, not a
measurement: it is right to a small factor, which is what a refusal needs (``platoons.agents =
10000`` asks for about 88 GB, and was killed by the out-of-memory killer at 24 GB).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from platoon.config import ScenarioConfig

__all__ = ["MemoryEstimate", "InsufficientMemoryError", "estimate_memory", "available_memory",
           "check_memory"]

#: Arrays of the size of ``P`` the estimator keeps (``P``, ``A P``, ``S``, update work).
ESTIMATOR_COPIES = 5
#: Doubles recorded and derived per agent slot and step (states, commands, covariance entries,
#: variances, standard deviations, NEES, separation, path errors, the summary's errors).
DOUBLES_PER_AGENT_STEP = 40
#: Bytes per agent pair and platoon (collision times and flags, radar pairs in range).
PAIR_BYTES = 40
#: Interpreter, NumPy, CasADi and the generated functions.
BASELINE_BYTES = 300 * 2**20


class InsufficientMemoryError(ValueError):
    """A run that needs more memory than the machine has (refused before any work)."""


@dataclass(frozen=True)
class MemoryEstimate:
    """Memory a run needs, by term (bytes).

    Attributes
    ----------
    estimator : int
        The filters' covariances and work arrays.
    recording : int
        The per-step records and the result derived from them.
    pairs : int
        Per-pair arrays.
    baseline : int
        Interpreter and libraries.
    filters, states : int
        ``B_e`` filters of ``N`` states each.
    """

    estimator: int
    recording: int
    pairs: int
    baseline: int
    filters: int
    states: int

    @property
    def total(self) -> int:
        """Sum of the terms (bytes)."""
        return self.estimator + self.recording + self.pairs + self.baseline


def estimate_memory(config: ScenarioConfig) -> MemoryEstimate:
    """Memory a run of ``config`` needs (see the module docstring for the model).

    Parameters
    ----------
    config : platoon.config.ScenarioConfig

    Returns
    -------
    MemoryEstimate
    """
    B, n = config.n_platoons, config.max_agents
    fleet = config.estimator.scope == "fleet"
    filters, slots = (1, B * n) if fleet else (B, n)
    N = 4 * slots
    return MemoryEstimate(
        estimator=ESTIMATOR_COPIES * filters * N * N * 8,
        recording=DOUBLES_PER_AGENT_STEP * _recorded_samples(config) * B * n * 8,
        pairs=PAIR_BYTES * B * n * n,
        baseline=BASELINE_BYTES,
        filters=filters,
        states=N,
    )


def _recorded_samples(config) -> int:
    """Samples held in memory at once: the whole run, or one chunk when it streams to disk."""
    T, every = config.n_steps, config.recording_every
    samples = T // every + 1 + (T % every != 0)
    return min(samples, config.chunk_records) if config.streamed else samples


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def available_memory() -> int | None:
    """Memory this process may still use (bytes), or None if it cannot be found.

    Returns
    -------
    int or None
        ``MemAvailable`` of ``/proc/meminfo`` (else free physical pages from
        :func:`os.sysconf`), capped by the cgroup's limit minus its usage when there is one.
    """
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        avail = None
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    cgroup = Path("/sys/fs/cgroup")
    for limit_file, usage_file in (("memory.max", "memory.current"),
                                   ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes")):
        limit, usage = _read_int(cgroup / limit_file), _read_int(cgroup / usage_file)
        if limit is not None and usage is not None and limit < 2**60:
            room = max(limit - usage, 0)
            avail = room if avail is None else min(avail, room)
            break
    return avail


def _gb(nbytes: int) -> str:
    return f"{nbytes / 1e9:.1f} GB" if nbytes >= 1e8 else f"{nbytes / 1e6:.0f} MB"


def check_memory(config: ScenarioConfig, *, available: int | None = None,
                 parallel: int = 1) -> MemoryEstimate:
    """Refuse a run whose memory estimate exceeds what the machine has, before any work.

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
    available : int, optional
        Bytes available; default :func:`available_memory` (no check if that is unknown).
    parallel : int
        Runs of this size at the same time (the local workers of a sweep): the estimate is
        multiplied by it.

    Returns
    -------
    MemoryEstimate

    Raises
    ------
    InsufficientMemoryError
        With the estimate by term, the memory available and what to change.
    """
    if isinstance(parallel, bool) or not isinstance(parallel, int) or parallel < 1:
        raise ValueError(f"parallel must be a positive integer, got {parallel!r}")
    est = estimate_memory(config)
    available = available_memory() if available is None else available
    if available is None or est.total * parallel <= available:
        return est
    if est.estimator >= est.recording:
        way_out = (f"fewer agents per filter (platoons.agents; with estimator.scope = "
                   f"\"{config.estimator.scope}\" one filter has {est.states} states)"
                   + (", or estimator.scope = \"platoon\"" if config.estimator.scope == "fleet" else ""))
    else:
        way_out = "a shorter duration_s, a larger dt_s or fewer agents"
    times = f" x {parallel} runs at once" if parallel > 1 else ""
    if parallel > 1:
        way_out += " (or fewer --workers)"
    raise InsufficientMemoryError(
        f"{config.source}: this run needs about {_gb(est.total)} of memory{times} (estimator "
        f"{_gb(est.estimator)}: {est.filters} filter(s) of {est.states} states; recording "
        f"{_gb(est.recording)}) but {_gb(available)} is available; use {way_out}"
    )
