"""
The replay engine of ``replay --verify``: fresh module nodes fed the recorded inputs, step by step.

:class:`Replay` is the ROS side (a node with each module's publishers and command subscription,
the module_controller processes); :func:`run_verify` steps it through a :class:`Recording`'s
episodes and compares each answer with the recorded command (:mod:`.compare`).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
import rclpy
import yaml

from reconfig_insmc.bag import header_stamp_ns as _stamp_ns
from reconfig_insmc.core.interfaces import LEAVING
from reconfig_insmc.core.interfaces import MODULES as MODULES_TOPIC
from reconfig_insmc.core import interfaces
from reconfig_insmc.ros import common as rc
from reconfig_insmc.ros.common import events_executor
from reconfig_insmc.runner import Supervisor, ros_environment
from reconfig_insmc.verify.compare import equal, recorded_effort, Result, shown
from reconfig_insmc.verify.recording import Episode, Recording

ANSWER_TIMEOUT_S = 5.0  #: wall-clock limit for a module's command of one step
SILENT_GRACE_S = 0.5  #: a step recorded without a command: how long the replay must stay silent
START_TIMEOUT_S = 60.0  #: limit for fresh nodes to announce themselves and match


class VerifyFailure(RuntimeError):
    """The replay could not be carried out (a node died or did not match, exit 1)."""


class Replay:
    """
    The verifier's ROS side.

    A node with each module's publishers and command subscription, and the module_controller
    processes (runner.Supervisor).
    """

    def __init__(self, domain_id: int, logdir: Path, timeout_s: float):
        env = ros_environment(domain_id)
        env.pop("ROS_STATIC_PEERS", None)  # a replay stays on this machine
        # The verifier's own node needs them too, and the RMW reads the discovery range, the
        # RMW and the static peers from this process's environment at init: rclpy.init takes
        # the domain, not those. So they are set here, as the children get them in ``env``.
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

        self.executor = events_executor(self.ctx)
        self.executor.add_node(self.node)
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
        replay = Replay(domain_id, logdir, timeout_s)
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
                            f"{why}; recorded u={shown(recorded_effort(r[k]))}"
                        )
                        return res
                    if not e:
                        if got is not None and got[0] == k_ns:
                            res.divergence = (
                                f"divergence at step k={k} (t={t:.6f} s, episode "
                                f"{ep.index}), module "
                                f"{m}: recorded no command, replayed "
                                f"u={shown(recorded_effort(got[1]))}"
                            )
                            return res
                        res.silent += 1
                        continue
                    if got[1] != r[k]:  # any byte differs: compare the values
                        a, b = recorded_effort(r[k]), recorded_effort(got[1])
                        if not equal(a, b, tolerance):
                            diff = (
                                f" (difference {abs(a[0] - b[0]):.3e} N m)"
                                if len(a) == len(b) == 1 and math.isfinite(a[0] - b[0])
                                else ""
                            )
                            res.divergence = (
                                f"divergence at step k={k} (t={t:.6f} s, episode "
                                f"{ep.index}), module "
                                f"{m}: recorded u={shown(a)} N m, replayed u={shown(b)} N m{diff}"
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
