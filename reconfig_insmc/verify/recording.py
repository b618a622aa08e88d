"""
What a recording says for ``replay --verify``.

Its episodes, each module's recorded inputs and commands, and the announcement (parameters) of
the node that ran each module in each episode.

The rules by which an announcement is chosen are in the package's docstring
(:mod:`reconfig_insmc.verify`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List

from mcap.reader import make_reader

from reconfig_insmc.analysis.recordings import episodes as run_episodes
from reconfig_insmc.bag import (
    decode_message,
    header_stamp_ns as _stamp_ns,
    McapIOError,
    READ_ERRORS,
    read_run_meta,
    resolve_input,
)
from reconfig_insmc.core.interfaces import (
    INTERFACE_VERSION,
    interface_version,
    LEAVING,
    PARAM_PREFIX,
)
from reconfig_insmc.core.interfaces import MODULES as MODULES_TOPIC


#: the interface versions whose recordings a replay can check: 3 changed the announcements
#: and the held module's state, not the steps a replay feeds the module nodes
VERIFIABLE_VERSIONS = (2, INTERFACE_VERSION)


class VerifyInputError(ValueError):
    """The file cannot be verified (bad input, exit 2); the message says why."""


@dataclass
class Announcement:
    pos: int  # position in file order among the messages read
    module: str
    message: str
    instance: str
    params: dict

    @property
    def leaving(self) -> bool:
        return self.message == LEAVING


@dataclass
class Episode:
    index: int
    config: str
    modules: List[str]
    start_step: int
    steps: int
    announcement: Dict[str, Announcement] = field(default_factory=dict)


@dataclass
class Recording:
    path: Path
    period_ns: int
    episodes: List[Episode]
    state: Dict[str, Dict[int, bytes]]  # module -> step -> recorded CDR bytes
    reference: Dict[str, List[tuple]]  # module -> [(first step of the chunk, bytes)], file order
    command: Dict[str, Dict[int, bytes]]
    first_pos: Dict[str, Dict[int, int]]  # module -> step -> file position of its first input


def load_recording(path) -> Recording:
    """Read what the check needs; VerifyInputError for anything but a usable run recording."""
    try:
        file = resolve_input(path)
    except McapIOError as exc:
        raise VerifyInputError(str(exc)) from None
    try:
        meta = read_run_meta(file)
        eps_json = run_episodes(file)
    except ValueError as exc:
        raise VerifyInputError(str(exc)) from None
    try:
        period_ns = int(round(float(meta["control_period_s"]) * 1e9))
        if period_ns <= 0:
            raise ValueError
    except (KeyError, TypeError, ValueError):
        raise VerifyInputError(
            f"{file}: run description lacks a positive control_period_s"
        ) from None

    version = interface_version(meta)
    if version not in VERIFIABLE_VERSIONS:
        raise VerifyInputError(
            f"{file}: recorded with interface version {version}; replay --verify checks "
            f"version {' and '.join(map(str, VERIFIABLE_VERSIONS))} recordings only (info and "
            "plot read it)"
        )
    state: Dict[str, Dict[int, bytes]] = {}
    reference: Dict[str, List[tuple]] = {}
    samples: Dict[str, set] = {}  # module -> the steps its recorded chunks have samples of
    command: Dict[str, Dict[int, bytes]] = {}
    first_pos: Dict[str, Dict[int, int]] = {}
    anns: Dict[str, List[Announcement]] = {}
    errors = (*READ_ERRORS, IndexError)
    try:
        with open(file, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            if summary is None:
                raise VerifyInputError(
                    f"{file}: MCAP file without summary (cut short?); run "
                    f"'reconfig-insmc recover {file}' first"
                )
            wanted = [
                c.topic
                for c in summary.channels.values()
                if c.topic == MODULES_TOPIC
                or (
                    c.topic.count("/") == 2
                    and c.topic.rsplit("/", 1)[-1] in ("state", "reference", "command")
                )
            ]
            for pos, (_schema, channel, message) in enumerate(
                reader.iter_messages(topics=wanted, log_time_order=False)
            ):
                topic, data = channel.topic, bytes(message.data)
                if topic == MODULES_TOPIC:
                    try:
                        s = decode_message(data, "diagnostic_msgs/msg/DiagnosticStatus")
                    except Exception as exc:  # noqa: BLE001 - rclpy raises various types
                        raise VerifyInputError(
                            f"{file}: {MODULES_TOPIC}: undecodable announcement: {exc}"
                        ) from None
                    values = {kv.key: kv.value for kv in s.values}
                    params = {}
                    for key, text in values.items():
                        if key.startswith(PARAM_PREFIX):
                            try:
                                params[key[len(PARAM_PREFIX):]] = json.loads(text)
                            except ValueError:
                                raise VerifyInputError(
                                    f"{file}: {MODULES_TOPIC}: announcement of {s.name}: "
                                    f"{key} is not JSON: {text[:60]!r}"
                                ) from None
                    anns.setdefault(s.name, []).append(
                        Announcement(pos, s.name, s.message, values.get("instance", ""), params)
                    )
                    continue
                _, module, kind = topic.split("/")
                if kind == "reference":
                    chunk = decode_message(data, "trajectory_msgs/msg/JointTrajectory")
                    steps = chunk_steps(file, topic, chunk)
                    steps = [s // period_ns for s in steps if s % period_ns == 0]
                    reference.setdefault(module, []).append((min(steps, default=0), data))
                    samples.setdefault(module, set()).update(steps)
                    continue
                k, r = divmod(_stamp_ns(data), period_ns)
                if r:
                    raise VerifyInputError(
                        f"{file}: {topic}: stamp {_stamp_ns(data)} ns is not a multiple of "
                        f"the control period {period_ns} ns"
                    )
                store = {"state": state, "command": command}[kind].setdefault(module, {})
                if k in store:
                    raise VerifyInputError(f"{file}: {topic}: step k={k} recorded twice")
                store[k] = data
                if kind != "command":
                    first_pos.setdefault(module, {}).setdefault(k, pos)
    except errors as exc:
        raise VerifyInputError(f"{file}: unreadable MCAP ({type(exc).__name__}: {exc})") from None

    if eps_json:
        try:
            episodes = [
                Episode(
                    int(e["episode"]),
                    str(e.get("config", "?")),
                    [str(m) for m in e["modules"]],
                    int(e["start_step"]),
                    int(e["steps"]),
                )
                for e in eps_json
            ]
        except (KeyError, TypeError, ValueError):
            raise VerifyInputError(
                f"{file}: /run_status: 'episodes' lacks episode/modules/start_step/steps"
            ) from None
        if any(int(e.get("period_ns", period_ns)) != period_ns for e in eps_json):
            raise VerifyInputError(
                f"{file}: an episode's period_ns differs from the run's control period"
            )
    else:  # a recording made before episodes were recorded: one episode, the run's joints
        joints = [str(j) for j in meta.get("joint_names", [])]
        if not joints:
            raise VerifyInputError(
                f"{file}: run description names no joints and /run_status no episodes"
            )
        steps = sorted(state.get(joints[0], {}))
        episodes = [
            Episode(0, str(meta.get("config", "?")), joints, steps[0] if steps else 0, len(steps))
        ]
    episodes = [e for e in episodes if e.steps > 0]
    if not episodes:
        raise VerifyInputError(f"{file}: no steps recorded")
    if not anns:
        raise VerifyInputError(
            f"{file}: no module announcements on {MODULES_TOPIC}: cannot tell the "
            "modules' parameters"
        )
    for ep in episodes:
        for m in ep.modules:
            for kind, store in (("state", state), ("reference", samples)):
                missing = [
                    k
                    for k in range(ep.start_step, ep.start_step + ep.steps)
                    if k not in store.get(m, ())
                ]
                if missing:
                    raise VerifyInputError(
                        f"{file}: /{m}/{kind}: {len(missing)} of episode {ep.index}'s "
                        f"{ep.steps} steps missing, first k={missing[0]}"
                    )
            if not any(
                k in command.get(m, {}) for k in range(ep.start_step, ep.start_step + ep.steps)
            ):
                raise VerifyInputError(
                    f"{file}: /{m}/command: no recorded command in episode {ep.index}: "
                    "nothing to compare"
                )
            ep.announcement[m] = announcement_for(
                file, anns.get(m, []), m, ep, first_pos[m][ep.start_step]
            )
    return Recording(file, period_ns, episodes, state, reference, command, first_pos)


def chunk_steps(file: Path, topic: str, msg) -> List[int]:
    """Return the sample times (ns) of a recorded reference chunk (docs/interfaces.md)."""
    start = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return [
        start + p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
        for p in msg.points
    ]


def announcement_for(
    file: Path, anns: List[Announcement], module: str, ep: Episode, pos: int
) -> Announcement:
    """Find the announcement of the node that ran ``module`` in episode ``ep`` (module doc)."""
    if not anns:
        raise VerifyInputError(
            f"{file}: no announcement of module {module} on {MODULES_TOPIC}: cannot tell "
            "its parameters"
        )
    left = {a.instance for a in anns if a.leaving and a.pos < pos}
    alive = [a for a in anns if not a.leaving and a.instance not in left]
    before = [a for a in alive if a.pos < pos]
    chosen = before[-1] if before else next((a for a in alive if a.pos > pos), None)
    if chosen is None:
        raise VerifyInputError(
            f"{file}: no announcement of a running node of module {module} for episode "
            f"{ep.index} (steps from k={ep.start_step})"
        )
    if not chosen.params:
        raise VerifyInputError(
            f"{file}: the announcement of module {module} carries no parameters "
            f"({PARAM_PREFIX}<name>): recorded by an older version, cannot verify"
        )
    return chosen
