"""
What the stepping needs from the simulator: the one interface between the two.

The steppers (:class:`~reconfig_insmc.ros.sim_stepping.Lockstep`,
:class:`~reconfig_insmc.ros.sim_realtime.Realtime`) read the simulator's state through the
attributes named here and change it only through its methods: a module lost
(:meth:`SimulatorPort.record_loss`) or rejoined (:meth:`SimulatorPort.record_rejoin`), an event
(:meth:`SimulatorPort.add_event`), the executor events owed (:meth:`take_directly_counted`).
The simulator (:class:`~reconfig_insmc.ros.plant_simulator.PlantSimulator`) implements it and
owns its state; ``test/test_ros_stepping.py`` checks both sides: the simulator has every
member, the steppers use no other and assign none.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Protocol

from reconfig_insmc.core.plant import PlantEvent


class SimulatorPort(Protocol):
    """
    The simulator as the steppers see it; the attributes are theirs to read, not to assign.

    Units: stamps in ns of sim time, torques in N m, wall times in s (``time.perf_counter``).
    """

    #: the arm's modules, in slot order
    names: list[str]
    #: the node's parameters (``step_timeout_s``, ``timeout_policy``, ...)
    p: dict
    #: the :class:`~reconfig_insmc.core.simulation.SimulationCore` (``observe``, ``apply``,
    #: ``h`` in s, ``period_ns``)
    core: Any
    #: the :class:`~reconfig_insmc.ros.sim_assembly.ModuleSet`: announcements, ``lost``
    modules: Any
    #: the :class:`~reconfig_insmc.ros.sim_episodes.Episodes`: ``k0``, ``flush()``
    episodes: Any
    #: the :class:`~reconfig_insmc.ros.sim_reference.ReferenceChunks`: ``first``
    chunks: Any
    #: the :class:`~reconfig_insmc.ros.sim_assembly.RecorderMatching`
    recorder_matching: Any
    #: per slot: the stamp of the last command (ns), its torque, the torque before it, and
    #: the wall time it was taken
    cmd_stamp: list[int]
    cmd_u: list[float]
    cmd_prev_u: list[float]
    cmd_wall: list[float]
    #: per lost module: the torque its motor gets (the timeout policy's), its last stamp (ns)
    held_u: dict[str, float]
    lost_stamp: dict[str, int]
    #: whether the executor (``ex``) runs the process's other nodes too (arm_host)
    shares_executor: bool
    ex: Any
    #: runs the callbacks that can wait (the recorder's) until a deadline (perf_counter;
    #: None: every one due); returns whether it ran one
    idle: Callable[[float | None], bool]

    def record_loss(self, i: int, held_u: float) -> None:
        """Mark module i lost: its motor gets ``held_u`` (N m) until it rejoins."""

    def record_rejoin(self, i: int) -> None:
        """Take lost module i back into the arm: its commands count again."""

    def add_event(self, ev: PlantEvent) -> None:
        """Add an event of the run (run time)."""

    def take_directly_counted(self) -> int:
        """Return the executor events of the messages taken directly since last asked."""

    def take_arm_news(self) -> int:
        """Take the announcements and the recorder's reports that have arrived; how many."""

    def get_logger(self) -> Any:
        """Return the node's logger."""

    def command_topic(self, name: str) -> str:
        """Return module ``name``'s command topic."""

    def spin_until(
        self, done: Callable[[], bool], deadline: float, clock=time.monotonic,
        step: bool = False, direct: bool = False,
    ) -> bool:
        """Serve the node's callbacks until ``done()`` or the deadline; return ``done()``."""

    def publish_step(self, k_ns: int, meas, refs, ahead: bool = True,
                     clock: bool = True) -> None:
        """Send the modules step ``k_ns``'s states (and the reference ahead, the clock)."""

    def publish_clock(self, k_ns: int) -> bool:
        """Send ``/clock`` for step ``k_ns`` if due; return whether it went out."""

    def publish_outputs(self, k: int, k_ns: int, row: dict, later=None) -> None:
        """Send step k's output topics (``later``: where work that can wait goes)."""

    def send_ahead(self, j: int) -> int:
        """Send the reference due at episode step j; return the chunk messages sent."""

    def reference_in_spare_time(self, j: int) -> bool:
        """Compute reference rows ahead in spare time; return whether some are left."""

    def restart_reference(self, i: int, j: int) -> None:
        """Start module i's reference again at episode step j."""

    def pause_due(self, k: int) -> str | None:
        """Return why the run pauses before step k, or None."""

    def progress(self, k: int, steps: int, last: list) -> None:
        """Report the run's progress at step k of ``steps``."""
