"""
The arm the simulator assembles from the modules that announced themselves on ``/modules``.

No node here: :class:`ModuleSet` keeps the announcements (who is on the arm, who left, who was
lost), :func:`match_arrangement` finds the arm description they form, :func:`check_layout`
says why they do not form a given one, :func:`assemble` loads it with the announced types.
"""

from __future__ import annotations

import json
import time

from reconfig_insmc.core import interfaces
from reconfig_insmc.core.config import ConfigError, load_arm_config

MOUNT_TOL = 1e-9  # m, rad: announced mounting equals a description's


class StartupError(RuntimeError):
    """The run cannot start: missing modules, wrong modules, or no matching subscribers."""


class ReconfigurationError(StartupError):
    """After a pause, the modules present form no arm the simulator knows."""


def _mount_of(a: dict):
    try:
        m = json.loads(a.get("mount", ""))
        return tuple(float(x) for x in m["xyz_m"]), tuple(float(x) for x in m["rpy_rad"])
    except (ValueError, KeyError, TypeError):
        return None


def _same_mount(announced, m) -> bool:
    if announced is None:
        return False
    xyz, rpy = announced
    want = tuple(m.mount_xyz) + tuple(m.mount_rpy)
    return (
        len(xyz) == 3
        and len(rpy) == 3
        and all(abs(a - b) <= MOUNT_TOL for a, b in zip(xyz + rpy, want))
    )


def match_arrangement(present: dict, catalogue: list):
    """
    Find the arm description that the modules ``present`` form; None if there is none.

    The first description of ``catalogue`` made of exactly the modules ``present`` (name ->
    announcement values), each at its announced chain index and mounting.
    """
    for cfg in catalogue:
        if sorted(m.name for m in cfg.modules) != sorted(present):
            continue
        if all(
            str(present[m.name].get("index")) == str(i)
            and _same_mount(_mount_of(present[m.name]), m)
            for i, m in enumerate(cfg.modules)
        ):
            return cfg
    return None


def check_layout(present: dict, layout) -> None:
    """Raise StartupError naming the first module announced elsewhere than ``layout`` says."""
    for i, m in enumerate(layout.modules):
        a = present[m.name]
        if int(a.get("index", -1)) != i:
            raise StartupError(
                f"module {m.name} announced chain index {a.get('index')}, but "
                f"{layout.path} places it at {i}"
            )
        if not _same_mount(_mount_of(a), m):
            raise StartupError(
                f"module {m.name} announced the mounting {a.get('mount')}, but "
                f"{layout.path} mounts it at xyz {list(m.mount_xyz)} m, rpy "
                f"{list(m.mount_rpy)} rad"
            )


def assemble(layout, present: dict):
    """Load the arm of ``layout`` with the module types the modules ``present`` announced."""
    overrides = {m.name: present[m.name]["type"] for m in layout.modules}
    try:
        return load_arm_config(layout.path, module_types=overrides)
    except ConfigError as exc:
        raise StartupError(f"cannot assemble the announced modules: {exc}") from None


class ModuleSet:
    """
    The modules as their announcements tell: present, leaving, lost, restarted.

    ``serial`` grows whenever the set of modules on the arm (or a place or a mounting) changes;
    ``lost`` maps a module that stopped answering to the node instance that did.
    """

    def __init__(self, log, refuse=None):
        self.log = log
        #: ``refuse(name, version, instance)``: called once per node instance whose
        #: announcement carries another interface version than this simulator's
        self.refuse = refuse or (lambda name, version, instance: None)
        #: module -> why its last node was refused (for the start-up error)
        self.refused: dict[str, str] = {}
        self._refused_instances: set = set()
        self.announced: dict[str, dict] = {}
        #: grows whenever a module's node instance or announced state changes: a stepper
        #: compares it once a step, and looks for replaced nodes only when it grew
        self.activity = 0
        self.serial = 0
        self.last_change = time.monotonic()
        self.lost: dict[str, str] = {}
        self.uncounted: set[str] = set()  # command topics of lost modules: counts unknown
        #: module -> the node instance whose commands the arm takes (set at an episode's start
        #: and at a rejoin): a node restarted before its old one was found lost announces
        #: itself first, and the lost instance is still the old one
        self.running: dict[str, str] = {}
        self.running_writer: dict[str, str] = {}  # module -> the command writer it announced

    def on_announce(self, msg) -> None:
        """Take one ``diagnostic_msgs/DiagnosticStatus`` announcement."""
        values = {
            kv.key: kv.value
            for kv in msg.values
            if not kv.key.startswith(interfaces.PARAM_PREFIX)
        }
        new = {"type": msg.hardware_id, "state": msg.message, **values}
        version = values.get(interfaces.INTERFACE_VERSION_KEY)
        if version != str(interfaces.INTERFACE_VERSION):
            # another version's module: never part of the arm (its announcement is not kept)
            instance = values.get("instance", "")
            version = version or "none (versions 1 and 2 announced none)"
            self.refused[msg.name] = f"refused: interface version {version}, not " + str(
                interfaces.INTERFACE_VERSION
            )
            if (msg.name, instance) not in self._refused_instances:
                self._refused_instances.add((msg.name, instance))
                self.refuse(msg.name, version, instance)
            return
        self.refused.pop(msg.name, None)
        old = self.announced.get(msg.name)
        self.announced[msg.name] = new
        if old is not None and (
            old.get("instance") != new.get("instance") or old["state"] != new["state"]
        ):
            self.activity += 1  # the steppers look for replaced nodes (Stepper.replaced)
        if (
            msg.name in self.lost
            and new["state"] != interfaces.LEAVING
            and new.get("instance") != self.lost[msg.name]
        ):
            self.log.info(
                f"module {msg.name} restarted (instance {new.get('instance')}): rejoining"
            )
            return  # a restart of a lost module: it rejoins when it answers a step
        if _place(old) != _place(new):
            self.serial += 1
            self.last_change = time.monotonic()

    def present(self) -> dict:
        """Return the modules on the arm now: announced and not leaving (name -> values)."""
        return {n: a for n, a in self.announced.items() if a["state"] != interfaces.LEAVING}

    def instance(self, name: str) -> str:
        """Return the node instance that announced module ``name`` last ("" if none)."""
        return self.announced.get(name, {}).get("instance", "")

    def answering(self, name: str) -> str:
        """Return the node instance the arm takes module ``name``'s commands from."""
        return self.running.get(name) or self.instance(name)

    def replaced(self, names) -> list[str]:
        """
        Return the modules of ``names`` that are not lost and whose node was replaced.

        A node restarted for a module announces itself with another instance; if the arm has
        not found the old one lost yet (its wait for a command has not timed out), the arm
        still takes the module's commands as the old node's: they may come from the new one.
        """
        return [
            n
            for n in names
            if n not in self.lost
            and n in self.running
            and n in self.announced
            and self.announced[n]["state"] != interfaces.LEAVING
            and (self.instance(n) != self.running[n] or self.inactive(n))
        ]

    def inactive(self, name: str) -> bool:
        """Tell whether module ``name``'s node announced itself deactivated (``inactive``)."""
        return self.announced.get(name, {}).get("state") == interfaces.INACTIVE

    def take(self, name: str) -> None:
        """Note that the arm takes module ``name``'s commands from its node as announced now."""
        self.running[name] = self.instance(name)
        self.running_writer[name] = self.announced.get(name, {}).get("writer", "")

    def same_writer(self, name: str) -> bool:
        """
        Tell whether module ``name``'s node announces the command writer the arm took.

        A node activated again keeps its writer: a reader that had matched it still has it.
        """
        w = self.announced.get(name, {}).get("writer", "")
        return bool(w) and w == self.running_writer.get(name)

    def restarted(self, name: str) -> bool:
        """Tell whether the lost module ``name`` is now announced by another node instance."""
        return self.instance(name) != self.lost[name]

    def command_subscribers(self, name: str) -> int | None:
        """Return how many readers module ``name``'s command writer reported (None: unknown)."""
        return self.matched_count(name, "command_subscribers")

    def matched_count(self, name: str, key: str) -> int | None:
        """Return the count ``key`` module ``name`` announced last (None: it announced none)."""
        a = self.announced.get(name, {})
        return int(a[key]) if key in a else None

    def forget_absent_lost(self) -> None:
        """Forget the lost modules that are no longer on the arm."""
        present = self.present()
        for n in list(self.lost):
            if n not in present:
                del self.lost[n]


def _place(a):
    if a is None:
        return None
    return (a["state"] == interfaces.LEAVING, a.get("index"), a.get("mount"), a["type"])


class RecorderMatching:
    """
    The publishers each of the recorder's readers has matched, as the recorder reports them.

    The writer of a killed node stays matched until its lease runs out (seconds), and the
    writer of the node restarted for it can match before or after that, even before the old
    node is found lost. So a count alone does not tell whether the new writer has matched;
    :meth:`matched_anew` does: since :meth:`watch` (when the arm began to take the module's
    commands from its present node, with one writer), the topic's count rose above its lowest.
    """

    def __init__(self):
        self.counts: dict[str, int] = {}
        self._floor: dict[str, int] = {}
        self._anew: dict[str, bool] = {}

    def update(self, counts: dict[str, int]) -> None:
        """Take a report of the recorder: topic -> publishers matched."""
        self.counts.update(counts)
        for t, floor in self._floor.items():
            c = self.counts.get(t, 0)
            if c > floor:
                self._anew[t] = True
            self._floor[t] = min(floor, c)

    def watch(self, topic: str) -> None:
        """Watch ``topic`` for a new publisher from now on (the present one is matched)."""
        self._floor[topic] = self.counts.get(topic, 0)
        self._anew[topic] = False

    def matched_anew(self, topic: str) -> bool:
        """Tell whether a publisher of ``topic`` has matched since :meth:`watch`."""
        return self._anew.get(topic, False)
