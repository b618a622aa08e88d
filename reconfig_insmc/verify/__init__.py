"""
``reconfig-insmc replay FILE.mcap --verify``: the regression check for controller changes.

The recorded inputs of every module (its ``state`` messages and ``reference`` chunks, the
recorded CDR bytes unchanged; each chunk before the first step it has a sample of) are fed,
step by step in lockstep, to fresh ``module_controller`` processes
started with the parameters the recorded nodes announced; each command they answer with is
compared with the recorded command of the same step (bitwise, or within ``--tolerance``). The
first difference is reported with its step, time, module and both values.

Which parameters, per episode (a re-assembled run has several, see
:func:`reconfig_insmc.analysis.recordings.episodes`):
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

Only recordings of interface version 2 or the current one (``core.interfaces.INTERFACE_VERSION``,
in the run description; ``VERIFIABLE_VERSIONS``) are verified; an older one is refused with one
line (exit 2).

Exit codes: 0 every command equal, 1 a divergence (or a module that does not answer, or a node
that fails), 2 bad input (no such file, not a run recording, no module announcements).

The package: :mod:`.recording` reads what was recorded, :mod:`.engine` replays it into fresh
module nodes and compares (:mod:`.compare`), :mod:`.report` is the command and its report.
"""

from reconfig_insmc.verify.compare import Result
from reconfig_insmc.verify.engine import (
    ANSWER_TIMEOUT_S,
    Replay,
    run_verify,
    SILENT_GRACE_S,
    START_TIMEOUT_S,
    VerifyFailure,
)
from reconfig_insmc.verify.recording import (
    announcement_for,
    Announcement,
    Episode,
    load_recording,
    Recording,
    VerifyInputError,
)
from reconfig_insmc.verify.report import EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_OK, verify_recording

__all__ = [
    "ANSWER_TIMEOUT_S",
    "Announcement",
    "announcement_for",
    "EXIT_BAD_INPUT",
    "EXIT_DIVERGED",
    "EXIT_OK",
    "Episode",
    "load_recording",
    "Recording",
    "Replay",
    "Result",
    "run_verify",
    "SILENT_GRACE_S",
    "START_TIMEOUT_S",
    "verify_recording",
    "VerifyFailure",
    "VerifyInputError",
]
