"""
The episodes of a run and its events, in the run's sim time.

An episode is one assembled arm from its first step to the next re-assembly. The plant of an
episode counts time from the episode's start; the run's events (and what ``/diagnostics`` and
``/run_status`` carry) count from the run's start.
"""

from __future__ import annotations

from reconfig_insmc.core.plant import PlantEvent


def in_run_time(e: PlantEvent, t0: float) -> PlantEvent:
    """Shift a plant event from episode time to the run's sim time (the episode began at t0)."""
    return PlantEvent(
        e.t + t0, e.kind, e.module, e.detail, e.count, None if e.t_end is None else e.t_end + t0
    )


class Episodes:
    """
    The run's episodes (``episodes``: one dict each, as ``/run_status`` carries them) and events.

    ``events`` holds the node's own events (run time); each episode's plant keeps its own list
    (episode time). :meth:`flush` hands every event not yet sent to ``publish``.
    """

    def __init__(self, publish):
        self.publish = publish
        self.episodes: list[dict] = []
        self.events: list[PlantEvent] = []
        self._plant: list = []  # (episode, its plant's events list)
        self._sent = 0
        self._plant_seen = 0
        self.k0 = 0  # first step of the current episode
        self.h = 0.0
        self._current_plant: list = []

    def add_plant(self, plant_events: list) -> None:
        """Register the events list of the plant of the episode that begins next."""
        self._plant.append((len(self.episodes), plant_events))
        self._current_plant = plant_events

    def begin(self, k: int, cfg, names: list[str], period_ns: int, h: float, why: str) -> dict:
        """Start an episode at step k with the arm ``cfg``; return its record."""
        c = cfg.constraint
        ep = {
            "episode": len(self.episodes),
            "config": cfg.name,
            "config_path": str(cfg.path),
            "modules": list(names),
            "start_step": k,
            "steps": 0,
            "period_ns": period_ns,
            "types": [m.type_name for m in cfg.modules],
            "gear_ratios": [m.gear_ratio for m in cfg.modules],
            "constraint": {
                "normal": list(c.normal),
                "offset": c.offset,
                "amplitude": c.amplitude,
                "omega": c.omega,
                "phase": c.phase,
                "ramp": c.ramp,
            },
        }
        self.episodes.append(ep)
        self.k0, self.h = k, h
        self._plant_seen = 0
        if ep["episode"] > 0:
            why = f"episode {ep['episode']}: {why}"
            self.events.append(PlantEvent(k * h, "reconfigured", ",".join(names), why))
        return ep

    def end(self, k: int) -> None:
        """Close the current episode before step k."""
        self.episodes[-1]["steps"] = k - self.episodes[-1]["start_step"]

    def flush(self) -> None:
        """Publish every event not yet sent: the node's, then the current plant's."""
        ev = self.events
        while self._sent < len(ev):
            self.publish(ev[self._sent])
            self._sent += 1
        pe = self._current_plant
        t0 = self.k0 * self.h
        while self._plant_seen < len(pe):
            e = pe[self._plant_seen]
            self._plant_seen += 1
            self.publish(in_run_time(e, t0))

    def all_events(self) -> list[PlantEvent]:
        """Return every event of the run in the run's sim time, sorted by time."""
        ev = list(self.events)
        for e_idx, plant_events in self._plant:
            if e_idx >= len(self.episodes):
                continue
            t0 = self.episodes[e_idx]["start_step"] * self.h
            ev += [in_run_time(e, t0) for e in plant_events]
        return sorted(ev, key=lambda e: e.t)

    def count(self) -> int:
        """Return how many events the run has had so far."""
        return len(self.events) + sum(len(pe) for _, pe in self._plant)

    def lost_intervals(self) -> list[dict]:
        """
        Return each time a module was out of the arm's loop: lost, and rejoined or not.

        One dict per ``module_lost`` event, in order: ``module``, ``t_lost`` (s, run time),
        ``t_rejoined`` (s, the module's next ``module_rejoined``; None if it never rejoined)
        and ``t_left`` (s, the re-assembly that took it off the arm before it rejoined, the
        ``reconfigured`` event of an arm without it; None if none did).
        """
        out: list[dict] = []
        open_: dict[str, dict] = {}
        for e in self.events:
            if e.kind == "module_lost":
                open_[e.module] = {
                    "module": e.module, "t_lost": e.t, "t_rejoined": None, "t_left": None
                }
                out.append(open_[e.module])
            elif e.kind == "module_rejoined" and e.module in open_:
                open_.pop(e.module)["t_rejoined"] = e.t
            elif e.kind == "reconfigured":
                on_arm = set(e.module.split(","))
                for name in [n for n in open_ if n not in on_arm]:
                    open_.pop(name)["t_left"] = e.t
        return out
