"""
``reconfig-insmc replay FILE.mcap --verify``: the regression check for controller changes.

The recorded inputs of every module (its ``state`` messages and ``reference`` chunks, the
recorded CDR bytes unchanged; each chunk before the first step it has a sample of) are fed,
step by step in lockstep, to fresh ``module_controller`` processes
started with the parameters the recorded nodes announced; each command they answer with is
compared with the recorded command of the same step (bitwise, or within ``--tolerance``). The
first difference is reported with its step, time, module and both values.

Which parameters, per episode (a re-assembled run has several, see ``mcap_analysis.episodes``):
every module node announces itself on ``/modules`` with its ``instance`` and ``param:<name>``
values. The recorder writes each message when it receives it, so the *file order* of the
recording is the order of arrival (``log_time`` of an announcement is only the latest ``/clock``
the recorder had seen, up to 10 steps early, so it is not used). For module m in episode e, let
P be the file position of m's ``state`` message of the episode's first step.
The announcement used is the last one of m before P that is not ``leaving`` and whose instance
has not left before P (a node restarted during the pause announces itself before the episode's
first step is published, because the simulator waits for that announcement); if the recorder got
it only after P, the first such announcement after P. Episodes of one module that share the
recorded instance share one replay node too, which then resets its controller at the episode
boundary from the recorded ``time_from_start``, as the recorded node did; a different instance
(a re-mounted module, or one that left and came back) gets a fresh node with that instance's
parameters.

A recorded step without a command of a module (the module was lost or refused the step) must stay
without an answer in the replay too; an answer there is a divergence.

Only recordings of the current interface version (``core.interfaces.INTERFACE_VERSION``, in the
run description) are verified; an older one is refused with one line (exit 2).

Exit codes: 0 every command equal, 1 a divergence (or a module that does not answer, or a node
that fails), 2 bad input (no such file, not a run recording, no module announcements).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import struct
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

# the recorded messages are decoded the one way recordings are (reconfig_insmc.bag)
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

EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT = 0, 1, 2
ANSWER_TIMEOUT_S = 5.0  #: wall-clock limit for a module's command of one step
SILENT_GRACE_S = 0.5  #: a step recorded without a command: how long the replay must stay silent
START_TIMEOUT_S = 60.0  #: limit for fresh nodes to announce themselves and match


class VerifyInputError(ValueError):
    """The file cannot be verified (bad input, exit 2); the message says why."""


class VerifyFailure(RuntimeError):
    """The replay could not be carried out (a node died or did not match, exit 1)."""


# --------------------------------------------------------------------------- the recording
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
    from mcap.reader import make_reader

    from reconfig_insmc.analysis.recordings import episodes as run_episodes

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
    if version != INTERFACE_VERSION:
        raise VerifyInputError(
            f"{file}: recorded with interface version {version}; replay --verify checks "
            f"version {INTERFACE_VERSION} recordings only (info and plot read it)"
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
                    steps = _chunk_steps(file, topic, chunk)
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
            ep.announcement[m] = _announcement_for(
                file, anns.get(m, []), m, ep, first_pos[m][ep.start_step]
            )
    return Recording(file, period_ns, episodes, state, reference, command, first_pos)


def _chunk_steps(file: Path, topic: str, msg) -> List[int]:
    """Return the sample times (ns) of a recorded reference chunk (docs/interfaces.md)."""
    start = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return [
        start + p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
        for p in msg.points
    ]


def _announcement_for(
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


# --------------------------------------------------------------------------- comparison
def _effort(data: bytes) -> List[float]:
    return [float(x) for x in decode_message(data, "sensor_msgs/msg/JointState").effort]


def _equal(a: List[float], b: List[float], tolerance: float) -> bool:
    if len(a) != len(b):
        return False
    if tolerance == 0.0:
        return all(struct.pack("<d", x) == struct.pack("<d", y) for x, y in zip(a, b))
    return all(x == y or abs(x - y) <= tolerance for x, y in zip(a, b))


def _show(v: List[float]) -> str:
    return repr(v[0]) if len(v) == 1 else repr(v)


@dataclass
class Result:
    compared: int = 0  # commands compared and equal
    steps: int = 0  # steps fully checked
    silent: int = 0  # steps recorded without a command that stayed silent
    per_episode: List[dict] = field(default_factory=list)
    divergence: Optional[str] = None  # the one line for stderr
    wall_s: float = 0.0


# --------------------------------------------------------------------------- the replay
class _Replay:
    """
    The verifier's ROS side.

    A node with each module's publishers and command subscription, and the module_controller
    processes (runner.Supervisor).
    """

    def __init__(self, domain_id: int, logdir: Path, timeout_s: float):
        import rclpy
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        from reconfig_insmc.runner import Supervisor, ros_environment

        env = ros_environment(domain_id)
        env.pop("ROS_STATIC_PEERS", None)  # a replay stays on this machine
        for k in (
            "ROS_DOMAIN_ID",
            "ROS_AUTOMATIC_DISCOVERY_RANGE",
            "RMW_IMPLEMENTATION",
            "AMENT_PREFIX_PATH",
        ):
            os.environ[k] = env[k]
        os.environ.pop("ROS_STATIC_PEERS", None)
        self.sup = Supervisor(env, logdir)
        self.logdir = logdir
        self.timeout_s = timeout_s
        self.ctx = rclpy.Context()
        rclpy.init(
            context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO
        )
        self.node = Node("replay_verify", context=self.ctx)
        from reconfig_insmc.ros.common import events_executor

        self.executor = events_executor(self.ctx)
        self.executor.add_node(self.node)
        from diagnostic_msgs.msg import DiagnosticStatus

        from reconfig_insmc.core import interfaces
        from reconfig_insmc.ros import common as rc

        self.rc = rc
        self.interfaces = interfaces
        self.announced: Dict[str, dict] = {}  # instance -> values of its latest announcement
        self.node.create_subscription(
            DiagnosticStatus, MODULES_TOPIC, self._on_announcement, rc.RECORDER_LATCHED_QOS
        )
        self.pub_state: Dict[str, object] = {}
        self.pub_ref: Dict[str, object] = {}
        self.answer: Dict[str, tuple] = {}  # module -> (stamp ns, CDR bytes) of its latest command
        #: id of a reference publisher -> header.stamp (ns) of the last chunk it sent
        self.reference_starts: Dict[int, int] = {}
        self.procs: Dict[str, tuple] = {}  # module -> (recorded instance, runner.Proc)
        self.params_dir = logdir / "params"
        self.params_dir.mkdir(parents=True, exist_ok=True)

    def _on_announcement(self, msg) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        inst = values.get("instance", "")
        if msg.message != LEAVING:
            self.announced[inst] = values

    def io(self, module: str) -> None:
        """Create the module's input publishers and its command subscription (once per module)."""
        if module in self.pub_state:
            return
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        t = self.interfaces.module_topics(module)
        self.pub_state[module] = self.node.create_publisher(
            JointState, t["state"], self.rc.STEP_QOS
        )
        self.pub_ref[module] = self.node.create_publisher(
            JointTrajectory, t["reference"], self.rc.STEP_QOS
        )
        answer = self.answer

        def on_command(data: bytes) -> None:
            answer[module] = (_stamp_ns(data), data)

        self.node.create_subscription(
            JointState, t["command"], on_command, self.rc.STEP_QOS, raw=True
        )

    def send_chunks(self, chunks, k: int) -> None:
        """
        Publish, in file order, each recorded reference chunk not sent yet that begins by step k.

        Before step k's state. A chunk that starts a reference episode (its ``header.stamp``
        differs from the last one sent on that topic) is waited for until the module has
        acknowledged it, as the simulator does at an episode's start: a node kept across a
        re-assembly still holds samples of the old episode for the new one's first steps,
        which the new chunk drops, and the state travels on another topic (about 3 s, until the
        writer's next heartbeat, once for all modules). Within an episode a
        state that comes before its step's sample waits in the module until the chunk is in
        (``ModuleController.on_state``), so those chunks are not waited for.
        """
        from rclpy.duration import Duration

        starts = self.reference_starts
        waits = []  # every module's chunk goes out before the first wait: the waits overlap
        for pub, recorded, sent in chunks:
            for i, (first, data) in enumerate(recorded):
                if first <= k and (id(recorded), i) not in sent:
                    sent.add((id(recorded), i))
                    pub.publish(data)
                    start = _stamp_ns(data)
                    if starts.get(id(pub)) != start:
                        starts[id(pub)] = start
                        waits.append(pub)
        for pub in waits:
            pub.wait_for_all_acked(Duration(seconds=self.timeout_s))

    def spin(self, done: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        ex = self.executor
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return done()
            ex.spin_once(timeout_sec=min(left, 0.05))
        return True

    # ------------------------------------------------------------------ module nodes
    def prepare(self, ep: Episode) -> List[str]:
        """
        Set up the nodes of episode ``ep``; return the modules whose node is new.

        Keep those that replay the same recorded instance, (re)start the others with the
        announced parameters, and wait until every one has matched.
        """
        import yaml

        fresh = []
        for m in ep.modules:
            ann = ep.announcement[m]
            self.io(m)
            have = self.procs.get(m)
            if have is not None and have[0] == ann.instance and have[1].popen.poll() is None:
                continue
            if have is not None:
                self._stop(m)
            params = dict(
                ann.params, module=m, announce=True
            )  # announce: the verifier waits for it
            path = self.params_dir / f"{m}@episode{ep.index}.yaml"
            path.write_text(
                "# reconfig-insmc replay --verify: the parameters recorded in the announcement "
                f"of instance {ann.instance}\n"
                + yaml.safe_dump(
                    {f"/{m}/controller": {"ros__parameters": params}}, sort_keys=False
                )
            )
            proc = self.sup.start(
                f"module_{m}@episode{ep.index}",
                "module",
                "module_controller",
                ["-r", f"__ns:=/{m}", "-r", "__node:=controller", "--params-file", str(path)],
            )
            self.procs[m] = (ann.instance, proc)
            fresh.append(m)
        if not fresh:
            return fresh
        cmd_topic = {m: self.interfaces.module_topics(m)["command"] for m in fresh}

        def matched(m: str) -> bool:
            proc = self.procs[m][1]
            prefix = f"{proc.pid}-"
            ann = next((v for i, v in self.announced.items() if i.startswith(prefix)), None)
            return (
                ann is not None
                and int(ann.get("command_subscribers", "0") or 0) >= 1
                and self.pub_state[m].get_subscription_count() >= 1
                and self.pub_ref[m].get_subscription_count() >= 1
                and self.node.count_publishers(cmd_topic[m]) >= 1
            )

        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            for m in fresh:
                proc = self.procs[m][1]
                code = proc.popen.poll()
                if code is not None:
                    raise VerifyFailure(
                        f"module_controller of {m} (episode {ep.index}) exited with code {code} "
                        f"before it matched: {self._tail(proc)}"
                    )
            if all(matched(m) for m in fresh):
                break
            if time.monotonic() > deadline:
                late = [m for m in fresh if not matched(m)]
                raise VerifyFailure(
                    f"module_controller of {', '.join(late)} did not announce itself and match "
                    f"within {START_TIMEOUT_S:g} s (logs in {self.logdir})"
                )
            self.spin(lambda: False, 0.05)
        # a reader can match a writer a little after the writer matched it (docs/interfaces.md)
        self.spin(lambda: False, 0.1)
        return fresh

    def _stop(self, m: str) -> None:
        _inst, proc = self.procs.pop(m)
        proc.expected_exit = True
        self.sup.stop(proc)
        topic = self.interfaces.module_topics(m)["command"]
        # the next node of this module must not be mistaken for the old one's endpoints
        self.spin(
            lambda: (
                self.pub_state[m].get_subscription_count() == 0
                and self.pub_ref[m].get_subscription_count() == 0
                and self.node.count_publishers(topic) == 0
            ),
            10.0,
        )

    def _tail(self, proc) -> str:
        try:
            lines = proc.log.read_text(errors="replace").strip().splitlines()
        except OSError:
            return f"(log {proc.log})"
        return " | ".join(s.strip() for s in lines[-4:])

    def died(self, m: str) -> Optional[str]:
        proc = self.procs[m][1]
        code = proc.popen.poll()
        return (
            None
            if code is None
            else f"its module_controller exited with code {code}: {self._tail(proc)}"
        )

    def close(self) -> None:
        try:
            self.sup.stop_all()
        finally:
            try:
                self.executor.shutdown(timeout_sec=1.0)
            except Exception:  # noqa: BLE001
                pass
            try:
                self.node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
            self.ctx.try_shutdown()


def run_verify(
    rec: Recording,
    *,
    domain_id: int,
    max_steps: Optional[int] = None,
    tolerance: float = 0.0,
    timeout_s: float = ANSWER_TIMEOUT_S,
    progress: Optional[Callable[[int, int, int], None]] = None,
    logdir: Optional[Path] = None,
) -> Result:
    """Replay ``rec`` into fresh module nodes in domain ``domain_id``; a divergence ends it."""
    res = Result()
    t_start = time.monotonic()
    total = sum(e.steps for e in rec.episodes)
    limit = total if max_steps is None else min(total, max_steps)
    own_dir = logdir is None
    logdir = Path(tempfile.mkdtemp(prefix="reconfig_insmc_verify_")) if own_dir else logdir
    keep_logs = False
    replay = None
    try:
        replay = _Replay(domain_id, logdir, timeout_s)
        done_steps = 0
        sent: set = set()  # (module, chunk index) published
        period = rec.period_ns
        for ep in rec.episodes:
            if done_steps >= limit:
                break
            n = min(ep.steps, limit - done_steps)
            fresh = replay.prepare(ep)
            mods = ep.modules
            pubs = [(replay.pub_state[m].publish, rec.state[m]) for m in mods]
            chunks = [(replay.pub_ref[m], rec.reference[m], sent) for m in mods]
            recorded = [rec.command.get(m, {}) for m in mods]
            answer = replay.answer
            compared_before = res.compared
            for k in range(ep.start_step, ep.start_step + n):
                k_ns = k * period
                replay.send_chunks(chunks, k)
                for pub_s, st in pubs:
                    pub_s(st[k])
                expect = [k in r for r in recorded]
                replay.spin(
                    lambda: all(
                        answer.get(m, (-1,))[0] == k_ns for m, e in zip(mods, expect) if e
                    ),
                    timeout_s,
                )
                if not all(
                    expect
                ):  # a step recorded without a command: the replay stays silent too
                    replay.spin(
                        lambda: any(
                            answer.get(m, (-1,))[0] == k_ns for m, e in zip(mods, expect) if not e
                        ),
                        SILENT_GRACE_S,
                    )
                t = k_ns / 1e9
                for m, e, r in zip(mods, expect, recorded):
                    got = answer.get(m)
                    if e and (got is None or got[0] != k_ns):
                        why = replay.died(m) or f"no command stamped t_k within {timeout_s:g} s"
                        res.divergence = (
                            f"module {m} did not answer step k={k} (t={t:.6f} s, episode "
                            f"{ep.index}): "
                            f"{why}; recorded u={_show(_effort(r[k]))}"
                        )
                        return res
                    if not e:
                        if got is not None and got[0] == k_ns:
                            res.divergence = (
                                f"divergence at step k={k} (t={t:.6f} s, episode "
                                f"{ep.index}), module "
                                f"{m}: recorded no command, replayed u={_show(_effort(got[1]))}"
                            )
                            return res
                        res.silent += 1
                        continue
                    if got[1] != r[k]:  # any byte differs: compare the values
                        a, b = _effort(r[k]), _effort(got[1])
                        if not _equal(a, b, tolerance):
                            diff = (
                                f" (difference {abs(a[0] - b[0]):.3e} N m)"
                                if len(a) == len(b) == 1 and math.isfinite(a[0] - b[0])
                                else ""
                            )
                            res.divergence = (
                                f"divergence at step k={k} (t={t:.6f} s, episode "
                                f"{ep.index}), module "
                                f"{m}: recorded u={_show(a)} N m, replayed u={_show(b)} N m{diff}"
                            )
                            return res
                    res.compared += 1
                res.steps += 1
                done_steps += 1
                if progress is not None:
                    progress(done_steps, limit, ep.index)
            res.per_episode.append(
                {
                    "episode": ep.index,
                    "config": ep.config,
                    "modules": list(mods),
                    "start_step": ep.start_step,
                    "steps": n,
                    "compared": res.compared - compared_before,
                    "new_nodes": fresh,
                }
            )
        return res
    except VerifyFailure:
        keep_logs = True  # the message names them
        raise
    finally:
        res.wall_s = time.monotonic() - t_start
        if replay is not None:
            replay.close()
        if own_dir and not keep_logs:
            shutil.rmtree(logdir, ignore_errors=True)


# --------------------------------------------------------------------------- the command
def _parse_options(args) -> tuple[Optional[int], float, Optional[int]]:
    def number(option, text, cast, low, high=None):
        if text is None:
            return None
        try:
            v = cast(text)
        except (TypeError, ValueError):
            raise VerifyInputError(
                f"{option}: not {'a whole' if cast is int else 'a'} number: {text!r}"
            ) from None
        if not math.isfinite(v) or v < low or (high is not None and v > high):
            raise VerifyInputError(
                f"{option} must be >= {low:g}{f' and <= {high:g}' if high is not None else ''}, "
                f"got {text!r}"
            )
        return v

    steps = number("--verify-steps", getattr(args, "verify_steps", None), int, 1)
    tol = number("--tolerance", getattr(args, "tolerance", None), float, 0.0)
    domain = number("--domain-id", getattr(args, "domain_id", None), int, 0, 232)
    return steps, (0.0 if tol is None else float(tol)), domain


class _Stopped(KeyboardInterrupt):
    pass


def _raise_stopped(signum, _frame):
    raise _Stopped(signal.Signals(signum).name)


def verify_recording(path, args) -> int:
    """
    Run ``replay FILE --verify [--verify-steps N] [--tolerance X] [--domain-id D]``.

    Return the exit code.
    """
    try:
        max_steps, tolerance, domain = _parse_options(args)
        if not Path(path).exists():
            raise VerifyInputError(f"no such recording: {path}")
        rec = load_recording(path)
    except VerifyInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from reconfig_insmc.runner import DomainLease, RunError

    total = sum(e.steps for e in rec.episodes)
    check = total if max_steps is None else min(total, max_steps)
    modules = list(dict.fromkeys(m for e in rec.episodes for m in e.modules))
    tty = sys.stderr.isatty()
    last = [0.0]

    def progress(done: int, limit: int, episode: int) -> None:
        now = time.monotonic()
        if tty and (now - last[0] > 0.1 or done == limit):
            last[0] = now
            sys.stderr.write(f"\rverify: episode {episode}, step {done}/{limit}")
            sys.stderr.flush()

    main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, _raise_stopped) for s in stops} if main else {}
    try:
        try:
            lease = DomainLease(domain)
        except RunError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_DIVERGED
        with lease:
            try:
                res = run_verify(
                    rec,
                    domain_id=lease.domain_id,
                    max_steps=max_steps,
                    tolerance=tolerance,
                    progress=progress,
                )
            except VerifyFailure as exc:
                if tty:
                    sys.stderr.write("\n")
                print(f"error: {exc}", file=sys.stderr)
                print(f"verify: FAILED: the replay could not be carried out ({rec.path})")
                return EXIT_DIVERGED
            except KeyboardInterrupt as exc:
                nl, by = "\n" if tty else "", f" by {exc}" if str(exc) else ""
                text = "the module nodes it started were stopped"
                print(f"{nl}verify: interrupted{by}; {text}", file=sys.stderr)
                return 130
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if tty:
        sys.stderr.write("\n")
    tol = "bitwise" if tolerance == 0 else f"within {tolerance:g} N m"
    for e in res.per_episode:
        print(
            f"episode {e['episode']} ({e['config']}, steps "
            f"{e['start_step']}..{e['start_step'] + e['steps'] - 1}): "
            f"{e['steps']} steps x {len(e['modules'])} modules ({', '.join(e['modules'])}), "
            f"{e['compared']} commands equal; nodes: "
            + ", ".join(f"{m} {'new' if m in e['new_nodes'] else 'kept'}" for m in e["modules"])
        )
    extra = f", {res.silent} steps without a command in both" if res.silent else ""
    if res.divergence is not None:
        print(res.divergence, file=sys.stderr)
        print(
            f"verify: FAILED: {res.steps} of {check} steps equal before the divergence "
            f"({res.compared} "
            f"commands equal {tol}{extra}); {rec.path}"
        )
        return EXIT_DIVERGED
    print(
        f"verify: OK: {res.steps} steps, {len(modules)} modules ({', '.join(modules)}), "
        f"{res.compared} commands "
        f"equal {tol}{extra}, {len(res.per_episode)} "
        f"episode{'s' if len(res.per_episode) != 1 else ''}, "
        f"{res.wall_s:.1f} s; {rec.path}"
    )
    return EXIT_OK
