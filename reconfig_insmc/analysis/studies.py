"""
The study engine: many independent simulation runs on a ``concurrent.futures`` executor.

Every study (``montecarlo``, ``sweep``, ``compare``) is a list of :class:`Task` s, each one run
of one law on one plant, and a :class:`StudySpec` naming what decides the runs. The engine

- runs the tasks on an executor: in this process (``jobs`` 1), on a pool of ``jobs`` spawned
  processes, or on a dask.distributed cluster (``scheduler``: an address ``tcp://HOST:8786``,
  or ``local:N`` for a ``LocalCluster`` of N single-threaded workers started here);
- appends each finished run to ``runs.csv`` as it arrives, flushed, under a first line
  ``# reconfig_insmc.study/1 {parameters}`` and the column names, so that an interrupted study
  (Ctrl-C, SIGKILL) keeps every finished run;
- with ``resume``, reads those rows back and runs only the missing tasks; a ``runs.csv`` of
  other parameters is refused;
- hands back the rows parsed from their own CSV cells and sorted in task order. A row's values
  are what its cells say (floats written with ``repr``, read back exactly), so the outputs of a
  study are the same bytes whether it ran in one go or was resumed, and whatever the executor.

Seeds never come from the scheduling: each task carries its seed, computed from its sample
index by the study (``SeedSequence(root).spawn``, see ``montecarlo.sample_seed``).

Why one file of this length: the engine's parts (executors, the journal, resume, progress)
share the task and row formats, and every study goes through all of them.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import dataclasses
import fcntl
import hashlib
import io
import json
import logging
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

from reconfig_insmc.core.registry import law_names

STUDY_FORMAT = "reconfig_insmc.study/1"
HEADER_PREFIX = "# " + STUDY_FORMAT + " "
#: the columns after the key columns, the seed, the drawn parameters and the metrics
TAIL_COLUMNS = ("steps", "aborted", "abort_detail", "events")
DISTRIBUTED_HINT = (
    "pip install 'reconfig_insmc[distributed]' (distributed==2026.8.0, dask==2026.8.0)"
)


class StudyError(ValueError):
    """Invalid study settings, a study that cannot be resumed, or no valid draw: says which."""


def available_laws() -> tuple[str, ...]:
    """Return the names of the control laws a study can run (the one list of them)."""
    return tuple(law_names())


def config_digest(cfg) -> str:
    """Return 16 hex digits of a hash of everything in ``cfg`` but its file paths."""
    d = dataclasses.asdict(dataclasses.replace(cfg, path="", catalogue_path="", extra={}))
    return hashlib.sha256(repr(d).encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- the study
@dataclasses.dataclass(frozen=True)
class Task:
    """
    One run: the key cells that name it, and the argument of the worker function.

    ``cells``: {key column: value} (a sample index, a law, a configuration, a grid point);
    ``run``: what the worker gets, ``(sample, law, seed, plant, duration_s, params)``.
    """

    cells: tuple
    run: tuple


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """
    What decides a study's runs, and the columns of its runs.csv.

    ``params`` (JSON-able) goes into runs.csv's first line and must match on a resume;
    ``key_columns`` name a task; ``param_columns`` are the drawn plant's values;
    ``metric_columns`` the flattened metrics (``montecarlo.flatten_metrics``).
    """

    params: dict
    key_columns: tuple
    param_columns: tuple
    metric_columns: tuple

    @property
    def columns(self) -> list[str]:
        return [*self.key_columns, "seed", *self.param_columns, *self.metric_columns,
                *TAIL_COLUMNS]

    def header_line(self) -> str:
        return HEADER_PREFIX + json.dumps(self.params, sort_keys=True, allow_nan=False)


def _event_text(e: dict) -> str:
    n = e.get("count", 1) or 1
    return f"{e['kind']}({e['module']})@{e['t']:.4f}" + (f"x{n}" if n > 1 else "")


_EVENT = re.compile(
    r"^(?P<kind>[^(]+)\((?P<module>[^)]*)\)@(?P<t>[-+0-9.eEinfa]+)(?:x(?P<n>\d+))?$"
)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def record(spec: StudySpec, task: Task, row: dict) -> list[str]:
    """Return the CSV cells of a finished run ``row`` (``montecarlo.run_sample``'s)."""
    ab = row["aborted"] or {}
    seed = row.get("seed")
    return (
        [str(v) for v in task.cells]
        + ["" if seed is None else str(int(seed))]
        + [repr(float(row["params"][k])) if k in row["params"] else ""
           for k in spec.param_columns]
        + [repr(float(row["metrics"][k])) if k in row["metrics"] else ""
           for k in spec.metric_columns]
        + [
            str(int(row["steps"])),
            ab.get("kind", ""),
            _one_line(ab.get("detail", "")),
            "; ".join(_event_text(e) for e in row["events"]),
        ]
    )


def _cell_value(text: str):
    return int(text) if re.fullmatch(r"-?\d+", text) else text


def parse_record(spec: StudySpec, cells: list[str]) -> dict:
    """
    Read a run back from its CSV cells.

    The row has the key columns, ``seed``, ``params``, ``metrics``, ``steps``, ``aborted``
    ({kind, detail} or None) and ``events`` ([{kind, module, t, count}]).

    Raises StudyError for cells that are not a row of ``spec``.
    """
    cols = spec.columns
    if len(cells) != len(cols):
        raise StudyError(f"a row of {len(cells)} cells where the study has {len(cols)} columns")
    d = dict(zip(cols, cells))
    try:
        row = {k: _cell_value(d[k]) for k in spec.key_columns}
        row["seed"] = int(d["seed"]) if d["seed"] else None
        row["params"] = {k: float(d[k]) for k in spec.param_columns if d[k] != ""}
        row["metrics"] = {k: float(d[k]) for k in spec.metric_columns if d[k] != ""}
        row["steps"] = int(d["steps"])
    except ValueError as exc:
        raise StudyError(f"a row that does not read as numbers: {exc}") from None
    row["aborted"] = {"kind": d["aborted"], "detail": d["abort_detail"]} if d["aborted"] else None
    events = []
    for text in filter(None, d["events"].split("; ")):
        m = _EVENT.match(text)
        if m is None:
            raise StudyError(f"an event that does not read: {text!r}")
        events.append({"kind": m["kind"], "module": m["module"], "t": float(m["t"]),
                       "count": int(m["n"] or 1)})
    row["events"] = events
    return row


def _csv_line(cells: list) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def runs_csv_text(spec: StudySpec, records: list[list[str]]) -> str:
    """Return runs.csv's text: the study line, the column names, then ``records``."""
    return spec.header_line() + "\n" + "".join(map(_csv_line, [spec.columns, *records]))


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` in one go: a temporary file, then renamed."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_runs_csv(path: Path, spec: StudySpec, records: list[list[str]]) -> None:
    """Write the finished runs.csv (in task order) in one go (:func:`write_text`)."""
    write_text(path, runs_csv_text(spec, records))


def summary_json(summary: dict) -> str:
    """Return summary.json's text: the same bytes for the same summary."""
    return json.dumps(summary, indent=2, allow_nan=False) + "\n"


def write_outputs(
    out: Path,
    spec: StudySpec,
    records: list[list[str]],
    summary: dict,
    figure: tuple[str, Callable[[Path], None]],
    texts: dict[str, str] | None = None,
) -> list[Path]:
    """
    Write a study's outputs in ``out`` and return their paths, in this order.

    ``runs.csv`` (``records``), ``summary.json`` (``summary``), then each of ``texts``
    ({file name: text}), then the figure: ``figure`` is (its file name, a function that draws
    it to a path).
    """
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "runs.csv", out / "summary.json"]
    write_runs_csv(paths[0], spec, records)
    write_text(paths[1], summary_json(summary))
    for name, text in (texts or {}).items():
        paths.append(out / name)
        write_text(paths[-1], text)
    paths.append(out / figure[0])
    figure[1](paths[-1])
    return paths


def read_journal(path: Path, spec: StudySpec) -> list[list[str]]:
    """
    Return the finished runs recorded in ``path`` by a study of ``spec``.

    A last line without its newline (the process was killed while writing it) is dropped from
    the file. Raises StudyError, one line, for a file of another study or other columns.
    """
    text = path.read_text()
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        with open(path, "r+") as fh:
            fh.truncate(len(text.encode()))
    lines = text.splitlines(keepends=True)
    if not lines or not lines[0].startswith(HEADER_PREFIX):
        raise StudyError(f"{path}: not the runs of a study (no '{HEADER_PREFIX.strip()}' line)")
    try:
        theirs = json.loads(lines[0][len(HEADER_PREFIX):])
    except ValueError:
        raise StudyError(f"{path}: its first line does not read as the study's parameters")
    if theirs != spec.params:
        diff = [
            f"{k} {json.dumps(theirs.get(k))} there, {json.dumps(spec.params.get(k))} here"
            for k in sorted(set(theirs) | set(spec.params))
            if theirs.get(k) != spec.params.get(k)
        ]
        raise StudyError(
            f"{path}: a study of other parameters ({'; '.join(diff)}): run it with the same "
            "parameters, or start a new one in another --out"
        )
    rows = list(csv.reader(lines[1:]))
    if not rows or rows[0] != spec.columns:
        raise StudyError(f"{path}: its columns are not this study's")
    return rows[1:]


# --------------------------------------------------------------------------- executors
class InlineExecutor(cf.Executor):
    """An executor that runs each call at once, in this process (``jobs`` 1)."""

    def submit(self, fn, /, *args, **kwargs):
        f = cf.Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except Exception as exc:  # Ctrl-C is not caught: it stops the study here
            f.set_exception(exc)
        return f


def _worker_init() -> None:
    """
    Set up a pool worker: Ctrl-C is the parent's to handle, and the worker ends with it.

    A parent killed outright (SIGKILL) cannot stop its pool: each worker watches its parent
    and exits once it is gone, instead of waiting for work that will not come.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the workers on Ctrl-C
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def default_jobs() -> int:
    """Return the number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _dask():
    try:
        import distributed  # the optional [distributed] extra
    except ImportError:
        raise StudyError(f"--scheduler needs dask.distributed: {DISTRIBUTED_HINT}") from None
    return distributed


def parse_scheduler(text: str) -> tuple[str, int | str]:
    """Return ("local", N) for ``local:N``, else ("address", text); StudyError if malformed."""
    if text.startswith("local:"):
        n = text[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise StudyError(f"--scheduler {text}: local:N needs a whole number N >= 1")
        return "local", int(n)
    if not re.fullmatch(r"(tcp|tls|inproc|ws|wss|ucx)://\S+|[\w.\-]+:\d+", text):
        raise StudyError(
            f"--scheduler {text!r}: not an address (tcp://HOST:PORT, HOST:PORT or local:N)"
        )
    return "address", text


@contextlib.contextmanager
def executor(jobs: int = 1, scheduler: str | None = None) -> Iterator[tuple[cf.Executor, str]]:
    """
    Yield (executor, description) for ``jobs`` local processes or a dask ``scheduler``.

    ``jobs`` 1 without a scheduler runs every task in this process.
    """
    if scheduler:
        kind, where = parse_scheduler(scheduler)
        distributed = _dask()
        with contextlib.ExitStack() as stack:
            if kind == "local":
                cluster = stack.enter_context(distributed.LocalCluster(
                    n_workers=where, threads_per_worker=1, processes=True,
                    host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR,
                ))
                target, what = cluster, f"dask LocalCluster of {where} workers"
            else:
                target, what = where, f"dask scheduler {where}"
            try:
                client = stack.enter_context(distributed.Client(target, timeout="10s"))
            except (OSError, TimeoutError) as exc:
                raise StudyError(f"--scheduler {scheduler}: cannot connect: "
                                 f"{_one_line(exc)}") from None
            yield client.get_executor(pure=False), what
        return
    if jobs <= 1:
        yield InlineExecutor(), "this process"
        return
    ctx = multiprocessing.get_context("spawn")
    pool = cf.ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init)
    try:
        yield pool, f"a pool of {jobs} processes"
    except BaseException:
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # the runs in progress: stop them now, not when they finish
            p.terminate()
        for p in procs:
            p.join(5)
        raise
    pool.shutdown(wait=True)


def _call(worker: Callable, run: tuple) -> tuple[dict, float]:
    t0 = time.perf_counter()
    row = worker(run)
    return row, time.perf_counter() - t0


def _results(ex: cf.Executor, worker: Callable, tasks: list, window: int):
    """
    Yield (task, worker's result) as they finish, with at most ``window`` tasks submitted.

    ``window`` 1 on this process: each run is handed back (and journaled) before the next.
    """
    it = iter(tasks)
    running: dict = {}
    while True:
        for task in it:
            running[ex.submit(_call, worker, task.run)] = task
            if len(running) >= window:
                break
        if not running:
            return
        finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
        for f in finished:
            yield running.pop(f), f.result()


# --------------------------------------------------------------------------- running
@dataclasses.dataclass
class StudyResult:
    """
    The rows of a study in task order (parsed from their cells) and how the run went.

    ``wall_s``: {task cells: wall-clock seconds of the run} for the runs done by this call;
    ``sim_s``: simulated seconds of those runs; ``done_before``: runs read from the journal.
    """

    rows: list[dict]
    records: list[list[str]]
    wall_time_s: float
    sim_s: float
    wall_s: dict
    done_before: int
    where: str
    jobs: int


def _sort_and_parse(spec, tasks, done):
    order = {tuple(str(v) for v in t.cells): i for i, t in enumerate(tasks)}
    records = sorted(done.values(), key=lambda r: order[tuple(r[: len(spec.key_columns)])])
    return records, [parse_record(spec, r) for r in records]


def unfinished_marker(journal: Path) -> Path:
    """Return the file that says ``journal`` is the runs of a study still under way."""
    return journal.with_name(journal.name + ".unfinished")


def _data_rows(journal: Path) -> int:
    with open(journal, "rb") as fh:
        return max(0, sum(1 for _ in fh) - 2)


def run_study(
    spec: StudySpec,
    tasks: list[Task],
    worker: Callable[[tuple], dict],
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    journal: Path | None = None,
    resume: bool = False,
    progress: Callable[[int, int, float], None] | None = None,
) -> StudyResult:
    """
    Run ``worker(task.run)`` for every task not yet in ``journal``; return the rows in order.

    ``journal`` (runs.csv) gets each finished run appended and flushed as it arrives, and
    ``runs.csv.unfinished`` beside it says so until the study is done; then runs.csv is
    rewritten in task order and the marker removed. Without ``resume`` the runs of an
    unfinished study are refused (they would be lost); those of a finished one are replaced.
    ``progress(done, total, sim_s)`` after each run.
    """
    keys = [tuple(str(v) for v in t.cells) for t in tasks]
    if len(set(keys)) != len(keys):
        raise StudyError("two tasks of the study have the same key")
    if scheduler:  # a bad address or no dask: one line before anything is written
        parse_scheduler(scheduler)
        _dask()
    with contextlib.ExitStack() as stack:
        if journal is not None:
            stack.enter_context(_only_study_in(journal))
        if threading.current_thread() is threading.main_thread():
            stack.enter_context(_sigterm_as_interrupt())
        return _run_study(spec, tasks, keys, worker, jobs, scheduler, journal, resume, progress)


@contextlib.contextmanager
def _only_study_in(journal: Path):
    """Hold a lock on the journal's directory: one study at a time writes there."""
    fd = os.open(journal.parent, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise StudyError(f"{journal.parent}: another study is running there") from None
        yield
    finally:
        os.close(fd)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM stops the study as Ctrl-C does: the workers stopped, the finished runs kept."""
    def stop(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_study(spec, tasks, keys, worker, jobs, scheduler, journal, resume, progress):
    known = set(keys)
    nkey = len(spec.key_columns)
    done: dict = {}
    marker = None if journal is None else unfinished_marker(journal)
    if resume:
        if journal is None or not journal.exists():
            raise StudyError(f"--resume: there is no {journal or 'runs.csv'} to resume")
        for r in read_journal(journal, spec):
            k = tuple(r[:nkey])
            if k not in known:
                raise StudyError(f"{journal}: a row {', '.join(k)} that is not a task of "
                                 "this study")
            parse_record(spec, r)
            done[k] = r
    elif journal is not None and journal.exists() and marker.exists() and _data_rows(journal):
        raise StudyError(
            f"{journal} holds the runs of an unfinished study: finish it with --resume, "
            "or give another --out"
        )
    pending = [t for t, k in zip(tasks, keys) if k not in done]
    done_before = len(done)
    wall_s: dict = {}
    sim_s = 0.0
    t0 = time.perf_counter()
    jobs = max(1, min(jobs, len(pending) or 1))
    window = 1 if not scheduler and jobs == 1 else (1024 if scheduler else 4 * jobs)
    fh = None
    try:
        with executor(jobs, scheduler) as (ex, where):
            if journal is not None:
                marker.touch()
                if resume:
                    fh = open(journal, "a", newline="")
                else:
                    fh = open(journal, "w", newline="")
                    fh.write(spec.header_line() + "\n" + _csv_line(spec.columns))
                    fh.flush()
            if progress is not None:
                progress(len(done), len(tasks), 0.0)
            for task, (row, wall) in _results(ex, worker, pending, window):
                rec = record(spec, task, row)
                if fh is not None:
                    fh.write(_csv_line(rec))
                    fh.flush()
                k = tuple(rec[:nkey])
                done[k] = rec
                wall_s[k] = wall
                sim_s += float(row.get("sim_s", 0.0))
                if progress is not None:
                    progress(len(done), len(tasks), sim_s)
    except KeyboardInterrupt:
        if journal is not None:
            print(
                f"interrupted: {len(done)} of {len(tasks)} runs kept in {journal}; "
                "the same command with --resume finishes the study",
                file=sys.stderr,
            )
        raise
    finally:
        if fh is not None:
            fh.close()
    records, rows = _sort_and_parse(spec, tasks, done)
    if journal is not None:
        write_runs_csv(journal, spec, records)
        marker.unlink(missing_ok=True)
    return StudyResult(rows, records, time.perf_counter() - t0, sim_s, wall_s, done_before,
                       where, jobs)


# --------------------------------------------------------------------------- console
def progress_bar(label: str) -> Callable[[int, int, float], None] | None:
    """
    Return a progress bar on stderr (tqdm: runs done, rate, ETA) when it is a terminal.

    None when stderr is not a terminal: a study run by a script prints nothing there.
    """
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    bar = None
    t0 = time.perf_counter()

    def show(done: int, total: int, sim_s: float) -> None:
        nonlocal bar
        if bar is None:
            try:
                cols, rows = os.get_terminal_size(sys.stderr.fileno())
            except OSError:
                cols = rows = 0
            # a terminal of no size (a bare pty) would get no bar at all: give it one
            size = ({"dynamic_ncols": True} if cols > 0 and rows > 0
                    else {"ncols": cols or 80, "nrows": rows or 24})
            bar = tqdm(total=total, initial=done, desc=label, unit="run", file=sys.stderr,
                       smoothing=0.1, **size)
        bar.update(done - bar.n)
        bar.set_postfix_str(f"{sim_s / max(time.perf_counter() - t0, 1e-9):.1f} sim s/s",
                            refresh=False)
        if done >= total:
            bar.close()

    return show


# --------------------------------------------------------------------------- a run's measures
#: the columns of a run's tracking, chattering (one per joint, summed) and wall-force measures
TRACKING = "end_effector.rms_error_m"
WALL_FORCE = "constraint.force_rms_n"


def tracking(row: dict) -> float | None:
    """Return the run's end-effector RMS error (m), None if it aborted."""
    return row["metrics"].get(TRACKING)


def chattering(row: dict, joints) -> float | None:
    """
    Return the run's motor-torque total variation summed over ``joints`` (N m/s).

    TV = sum_k |u_{k+1} - u_k| / T per joint (docs/outputs.md); None if the run aborted.
    """
    keys = [f"joints.{j}.torque_tv_nm_per_s" for j in joints]
    if not all(k in row["metrics"] for k in keys):
        return None
    return float(sum(row["metrics"][k] for k in keys))


def wall_force(row: dict) -> float | None:
    """Return the RMS of the constraint (wall) force of the run (N), None if it aborted."""
    return row["metrics"].get(WALL_FORCE)
