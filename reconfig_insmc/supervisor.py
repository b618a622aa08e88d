"""
The process supervisor of a run: its ROS domain, its environment, its processes.

:class:`DomainLease` holds a free ``ROS_DOMAIN_ID`` for the run (a lock file), and
:func:`ros_environment` is the environment of every process of the run (that domain,
discovery limited to this machine). :class:`Supervisor` starts each node as a process
(``python -P -m reconfig_insmc.ros.<node>``, its output in ``logs/<label>.log``) and stops every
process it started, by PID (SIGINT, then SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import fcntl
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from reconfig_insmc.core.interfaces import SUPERVISOR_ENV

DOMAIN_RANGE = range(1, 101)  # ROS_DOMAIN_ID values the runner hands out
LOCK_DIR = Path(tempfile.gettempdir()) / "reconfig_insmc_domains"


class RunError(RuntimeError):
    """The distributed run failed: the message names the process and the reason."""


# --------------------------------------------------------------------------- domain ids
class DomainLease:
    """Exclusive use of a ROS_DOMAIN_ID on this machine, through an flock'ed file."""

    def __init__(self, domain_id: int | None = None):
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        ids = [domain_id] if domain_id is not None else list(DOMAIN_RANGE)
        if domain_id is not None and not 0 <= domain_id <= 232:
            raise RunError(f"--domain-id must be in 0..232, got {domain_id}")
        for i in ids:
            fd = os.open(LOCK_DIR / f"{i}.lock", os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self.domain_id, self._fd = i, fd
            return
        raise RunError(
            f"ROS_DOMAIN_ID {domain_id} is in use by another run"
            if domain_id is not None
            else "no free ROS_DOMAIN_ID in 1..100"
        )

    def release(self) -> None:
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def ros_environment(domain_id: int) -> dict:
    """
    Return the environment of every process of a run: own domain, localhost-only discovery.

    ``ROS_STATIC_PEERS`` stays: with it, the runner's nodes also find the nodes started by hand
    on the hosts it names (docs/interfaces.md, "Several hosts").
    """
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["RMW_IMPLEMENTATION"] = env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    prefix = sys.prefix
    amt = env.get("AMENT_PREFIX_PATH", "")
    if prefix not in amt.split(os.pathsep):
        env["AMENT_PREFIX_PATH"] = prefix + (os.pathsep + amt if amt else "")
    env["PYTHONUNBUFFERED"] = "1"
    env[SUPERVISOR_ENV] = str(os.getpid())
    return env


class Stopped(KeyboardInterrupt):
    """The runner was asked to stop (SIGINT, SIGTERM, SIGHUP)."""


def raise_stopped(signum, _frame):
    raise Stopped(signal.Signals(signum).name)


# --------------------------------------------------------------------------- processes
@dataclass
class Proc:
    label: str
    role: str
    popen: subprocess.Popen
    log: Path
    expected_exit: bool = False
    threads: list = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.popen.pid


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def log_tail(path: Path, lines: int = 6) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join("    " + s for s in text[-lines:])


class Supervisor:
    """Starts the run's processes and stops every one of them, by PID."""

    def __init__(self, env: dict, logdir: Path):
        self.env, self.logdir = env, logdir
        self.procs: list[Proc] = []
        logdir.mkdir(parents=True, exist_ok=True)

    def start(
        self,
        label: str,
        role: str,
        module: str,
        ros_args: list[str],
        on_line: Callable[[str], None] | None = None,
        target: list[str] | None = None,
        extra_env: dict | None = None,
    ) -> Proc:
        """
        Start node ``module`` (``python -P -m reconfig_insmc.ros.<module> --ros-args ...``).

        Its output goes to ``logs/<label>.log``; ``target`` replaces the ``-m ...`` part
        (benchmarks run nodes under cProfile), ``extra_env`` adds variables.
        """
        target = target or ["-m", f"reconfig_insmc.ros.{module}"]
        # -P: "-m" would put the working directory first on sys.path, so that a checkout there
        # (another version of this package) would run the nodes instead of this runner's own
        safe = ["-P"] if target[0] == "-m" and sys.version_info >= (3, 11) else []
        cmd = [sys.executable, *safe, *target, "--ros-args", *ros_args]
        env = {**self.env, **(extra_env or {})}
        log = self.logdir / f"{label}.log"
        fh = open(log, "w")
        fh.write("$ " + shlex.join(cmd) + "\n")  # a line that works pasted into a shell
        fh.flush()
        try:
            p = subprocess.Popen(
                cmd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                bufsize=1,
                start_new_session=True,
            )
        except OSError as exc:
            fh.close()
            raise RunError(f"cannot start {label}: {exc}") from None
        proc = Proc(label, role, p, log)

        def pump():
            with fh:
                for line in p.stdout:
                    if on_line is not None and line.startswith(("progress ", "paused ")):
                        on_line(line)
                        continue
                    fh.write(line)
                    fh.flush()

        th = threading.Thread(target=pump, daemon=True)
        th.start()
        proc.threads.append(th)
        self.procs.append(proc)
        return proc

    def first_failure(self) -> Proc | None:
        for p in self.procs:
            code = p.popen.poll()
            if code is not None and (code != 0 or not p.expected_exit):
                return p
        return None

    def stop(self, proc: Proc, grace: float = 5.0) -> None:
        """SIGINT, then SIGTERM, then SIGKILL, to the process (by PID) and its group."""
        p = proc.popen
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if p.poll() is not None:
                break
            try:
                os.kill(p.pid, sig)
            except ProcessLookupError:
                break
            try:
                p.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        try:  # anything the node left behind in its session
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        for th in proc.threads:
            th.join(timeout=1.0)

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            self.stop(p)
