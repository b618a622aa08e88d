"""
``arm_host`` with timestamps around the steps of the state-to-command round trip.

    python benchmarks/_trace_host.py PLAN.json TRACE.pkl

Wraps, in this process only, the simulator's ``publish_step`` (the states going out), each
module's state callback, the controller's ``step``, every ``Publisher.publish`` and the
simulator's command callbacks with ``time.perf_counter`` stamps, runs ``arm_host`` with the
plan, and pickles the stamps at exit. Only for benchmarks/trace_round_trip.py: the wrappers
cost a few microseconds each.
"""

from __future__ import annotations

import atexit
import pickle
import sys
import time

from rclpy.publisher import Publisher

from reconfig_insmc.core import controllers
from reconfig_insmc.ros import arm_host
from reconfig_insmc.ros import module_controller as mc
from reconfig_insmc.ros import plant_simulator as ps

STAMPS: dict[str, list] = {"states": [], "module": [], "command": [], "control": [], "publish": []}


def _wrap() -> None:
    clock = time.perf_counter
    on_state, command_cb = mc.ModuleController.on_state, ps.PlantSimulator._command_cb
    publish_step, publish = ps.PlantSimulator.publish_step, Publisher.publish
    steps = [(cls, cls.step) for cls in (controllers.INSMCController, controllers.SMCController)]

    def traced_on_state(self, data):
        a = clock()
        on_state(self, data)
        STAMPS["module"].append((a, clock()))

    def traced_command_cb(self, name):
        cb = command_cb(self, name)

        def traced(data):
            a = clock()
            cb(data)
            STAMPS["command"].append((a, clock()))

        return traced

    def traced_publish_step(self, k_ns, *args, **kwargs):
        a = clock()
        publish_step(self, k_ns, *args, **kwargs)
        STAMPS["states"].append((a, clock()))

    def traced_publish(self, msg):
        a = clock()
        publish(self, msg)
        STAMPS["publish"].append((a, clock(), self.topic_name))

    for cls, step in steps:
        def traced_step(self, meas, ref, t, _step=step):
            a = clock()
            u = _step(self, meas, ref, t)
            STAMPS["control"].append((a, clock()))
            return u

        cls.step = traced_step
    mc.ModuleController.on_state = traced_on_state
    ps.PlantSimulator._command_cb = traced_command_cb
    ps.PlantSimulator.publish_step = traced_publish_step
    Publisher.publish = traced_publish


def main() -> int:
    plan, out = sys.argv[1], sys.argv[2]
    _wrap()
    atexit.register(lambda: pickle.dump(STAMPS, open(out, "wb")))
    return arm_host.main([plan])


if __name__ == "__main__":
    sys.exit(main())
