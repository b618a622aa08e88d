"""
The plant_simulator node with benchmark-only patches: what the run would cost without X.

    BENCH_WHATIF=free_plant,no_outputs python benchmarks/_whatif_simulator.py --ros-args ...
    BENCH_WHATIF=free_plant,no_outputs python benchmarks/_whatif_simulator.py PLAN.json

With a plan file (``launch_plan.host_plan``) it runs ``arm_host``, every node in one process,
with the patched simulator.

Patches (comma-separated in ``BENCH_WHATIF``; none = the unchanged node):

* ``free_plant``: ``SimulationCore.observe``/``apply`` return the first step's measurements,
  references and row (with the time updated) instead of solving the IK and integrating the
  plant: the step loop then costs only the messaging. The modules see a frozen arm, which is
  fine for timing and nothing else.
* ``no_outputs``: ``publish_outputs`` publishes nothing (no /joint_states, /constraint_force,
  /end_effector/*, /arm_markers, periodic /diagnostics), so the recorder expects none of them.
* ``no_clock``: no /clock message per step (and none is announced to the recorder).

Only for benchmarks/whatif_lockstep.py and profile_lockstep.py: the recordings of patched runs
are not valid results.
"""

from __future__ import annotations

import os
import sys

from reconfig_insmc.core import interfaces
from reconfig_insmc.ros import plant_simulator as ps
from reconfig_insmc.core.simulation import SimulationCore

PATCHES = {p.strip() for p in os.environ.get("BENCH_WHATIF", "").split(",") if p.strip()}
KNOWN = {"free_plant", "no_outputs", "no_clock"}


def _free_plant() -> None:
    observe, apply = SimulationCore.observe, SimulationCore.apply

    def fake_observe(self, k):
        if not hasattr(self, "_bench_obs"):
            self._bench_obs = observe(self, k)
        t = self.time(k)
        _, meas, refs = self._bench_obs
        return t, meas, refs

    def fake_apply(self, k, u, meas):
        if not hasattr(self, "_bench_row"):
            self._bench_row = apply(self, k, u, meas)
        row = dict(self._bench_row)
        row["t"] = self.time(k)
        return row

    SimulationCore.observe, SimulationCore.apply = fake_observe, fake_apply


def _no_outputs() -> None:
    ps.PlantSimulator.publish_outputs = lambda self, k, k_ns, row, later=None: None


def _no_clock() -> None:
    run, count = ps.PlantSimulator.run, ps.PlantSimulator.count

    class _Muted:
        """The real publisher (matching, acks, ...), except that publish() sends nothing."""

        def __init__(self, real):
            self._real = real

        def publish(self, msg):
            pass

        def __getattr__(self, name):
            return getattr(self._real, name)

    def patched_run(self):  # after start-up: the clock publisher has matched
        self.pub_clock = _Muted(self.pub_clock)
        return run(self)

    def patched_count(self, topic, n=1):
        if topic != interfaces.CLOCK:
            count(self, topic, n)

    ps.PlantSimulator.run, ps.PlantSimulator.count = patched_run, patched_count


def main() -> int:
    unknown = PATCHES - KNOWN
    if unknown:
        print(
            f"_whatif_simulator: unknown BENCH_WHATIF patch(es) {sorted(unknown)}; known: "
            f"{sorted(KNOWN)}",
            file=sys.stderr,
        )
        return 2
    for name in sorted(PATCHES):
        globals()[f"_{name}"]()
    if PATCHES:
        print(f"_whatif_simulator: patched {sorted(PATCHES)}", flush=True)
    if len(sys.argv) > 1 and sys.argv[1].endswith(".json"):
        from reconfig_insmc.ros import arm_host

        return arm_host.main(sys.argv[1:])
    return ps.main()


if __name__ == "__main__":
    sys.exit(main())
