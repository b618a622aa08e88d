"""
The reference, computed ahead of the plant and sent to the modules in chunks.

Each module gets its reference as ``trajectory_msgs/JointTrajectory`` chunks of
``REFERENCE_CHUNK_STEPS`` samples, the way joint_trajectory_controller takes trajectories:
``header.stamp`` is the start of the episode, point j holds the sample of the step at
``header.stamp + time_from_start`` (exact integer nanoseconds). The first two chunks go out
before the episode's first state; then, whenever a chunk has begun, the one after next. So per
step only the state goes to a module and its command comes back (docs/interfaces.md).
"""

from __future__ import annotations

from reconfig_insmc.core.interfaces import REFERENCE_CHUNK_STEPS
from reconfig_insmc.ros import cdr


class ReferenceAhead:
    """
    The samples of an episode's reference, computed ahead of the plant, in step order.

    The task's reference generator is stateful (its IK starts from the last solution), so its
    rows are computed once each, in increasing step order, by the core's
    :class:`~reconfig_insmc.core.simulation.ReferenceTrack`; a track that keeps its rows
    (``SimulationCore(cfg, share_reference=True)``) then hands ``observe`` the very numbers
    the in-process simulation computes, and the chunks the same numbers ahead of time.
    """

    def __init__(self, core):
        if not getattr(core.track, "keep", False):
            raise ValueError("the reference is sent ahead from a track that keeps its rows")
        self.track = core.track

    def ahead(self, end: int, intervals: int | None = None) -> None:
        """
        Compute the rows of the steps before ``end`` not computed yet.

        ``intervals``: start at most this many knot intervals (each an IK solve, a few hundred
        microseconds; the rows between are cheap); None: as many as it takes.
        """
        track = self.track
        if intervals is None:
            if end > track.next:
                track.row(end - 1)
            return
        while track.next < end:
            if track.next_starts_interval():
                if intervals <= 0:
                    return
                intervals -= 1
            track.row(track.next)

    def behind(self, end: int) -> bool:
        """Whether a row of the steps before ``end`` is still to be computed."""
        return self.track.next < end

    def sample(self, j: int, i: int) -> tuple[float, float, float]:
        """Return module i's (position, velocity, acceleration) at step j of the episode."""
        yr, dyr, ddyr = self.track.row(j)[:3]
        return float(yr[i]), float(dyr[i]), float(ddyr[i])


class ReferenceChunks:
    """Send one episode's reference chunks to its modules (``publish(i, bytes)``)."""

    def __init__(self, ahead: ReferenceAhead, names: list[str], steps: int, period_ns: int):
        self.ahead, self.names, self.steps, self.period_ns = ahead, names, steps, period_ns
        self.n = REFERENCE_CHUNK_STEPS
        self._layouts: dict[tuple, cdr.Layout] = {}
        self.sent = 0  # first step (of the episode) whose chunk has not gone out
        #: module -> the step of the episode its reference starts at again (a restarted node)
        self.first: dict[int, int] = {}

    def chunk(self, i: int, start_ns: int, j0: int, j1: int) -> bytes:
        """
        Return module i's chunk of steps j0..j1-1 of the episode that began at start_ns.

        Its ``header.stamp`` is the episode's start, or for a module whose reference started
        again at step r (:meth:`restart`) the time of step r, and ``time_from_start`` counts
        from there; the samples do not change.
        """
        r = self.first.get(i, 0)
        if j0 < r:
            raise ValueError(f"module {i}'s reference starts again at step {r}, not {j0}")
        key = (i, j1 - j0)
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = cdr.joint_trajectory_layout([self.names[i]], j1 - j0)
        values = []
        for j in range(j0, j1):
            tau = (j - r) * self.period_ns
            values += [*self.ahead.sample(j, i), tau // 1_000_000_000, tau % 1_000_000_000]
        return layout.pack(start_ns + r * self.period_ns, *values)

    def restart(self, i: int, r: int) -> list[tuple[int, int]]:
        """
        Start module i's reference again at step r of the episode; return the chunks to send.

        For a node restarted in the middle of an episode: its chunks then say that an episode
        of its own starts at step r, so it starts its controller there, the way every module
        does at an episode's start (docs/interfaces.md, "Reference chunks"). The chunks returned
        (:meth:`again`) hold what has gone out from step r on.
        """
        self.first[i] = r
        return self.again(r)

    def due(self, j: int) -> list[tuple[int, int]]:
        """
        Return the chunks (steps j0..j1-1) to send before step j of the episode.

        At a chunk's first step, every chunk up to two chunks ahead; at other steps none.
        """
        out: list[tuple[int, int]] = []
        if j % self.n:
            return out
        end = min(j + 2 * self.n, self.steps)
        while self.sent < end:
            j0 = self.sent
            self.sent = min(j0 + self.n, self.steps)
            out.append((j0, self.sent))
        return out

    def again(self, j: int) -> list[tuple[int, int]]:
        """
        Return the chunks (steps j0..j1-1) that repeat, from step j on, what has gone out.

        For a node restarted in the middle of an episode, which got none of the chunks sent
        before it matched: the piece up to the next chunk boundary, then whole chunks, up to
        :attr:`sent`.
        """
        out: list[tuple[int, int]] = []
        j0 = max(j, 0)
        while j0 < self.sent:
            j1 = min((j0 // self.n + 1) * self.n, self.sent)
            out.append((j0, j1))
            j0 = j1
        return out
