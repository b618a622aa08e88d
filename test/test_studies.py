"""Studies: the engine (executors, journal, resume), sweep, compare and their statistics."""

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from reconfig_insmc.analysis import leaderboard as lb
from reconfig_insmc.analysis import montecarlo as mc
from reconfig_insmc.analysis import studies, sweep
from reconfig_insmc.cli import main


def _cli(argv):
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def _run(verb: str, out: Path, *args, timeout=300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "reconfig_insmc.cli", verb, *args, "--out", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def _csv_rows(path: Path) -> tuple[dict, list[dict]]:
    with open(path, newline="") as fh:
        first = fh.readline()
        assert first.startswith("# reconfig_insmc.study/1 ")
        return json.loads(first[len("# reconfig_insmc.study/1 "):]), list(csv.DictReader(fh))


# --------------------------------------------------------------------------- statistics
def test_clopper_pearson_known_values():
    lo, hi = lb.clopper_pearson(0, 100)
    assert lo == 0.0 and hi == pytest.approx(0.0362, abs=5e-5)
    lo, hi = lb.clopper_pearson(14, 100)
    assert lo == pytest.approx(0.0787, abs=5e-5) and hi == pytest.approx(0.2237, abs=5e-5)


@pytest.mark.parametrize("n", [1, 7, 100, 1000])
def test_clopper_pearson_closed_forms_at_the_ends_and_symmetry(n):
    a = 0.025  # (1 - 0.95) / 2
    assert lb.clopper_pearson(0, n)[1] == pytest.approx(1 - a ** (1 / n), rel=1e-9)
    assert lb.clopper_pearson(n, n)[0] == pytest.approx(a ** (1 / n), rel=1e-9)
    for k in range(0, n + 1, max(1, n // 5)):
        lo, hi = lb.clopper_pearson(k, n)
        lo2, hi2 = lb.clopper_pearson(n - k, n)
        assert lo == pytest.approx(1 - hi2, abs=1e-12) and hi == pytest.approx(1 - lo2, abs=1e-12)
        assert lo <= k / n <= hi
    # the ends are where the binomial tails equal a
    lo, hi = lb.clopper_pearson(3, n) if n >= 3 else (None, None)
    if lo is not None:
        tail = sum(math.comb(n, i) * lo**i * (1 - lo) ** (n - i) for i in range(3, n + 1))
        assert tail == pytest.approx(a, rel=1e-6)
    assert lb.clopper_pearson(0, 0) == (0.0, 1.0)


def test_cvar_is_the_mean_of_the_worst_five_percent():
    values = list(np.random.default_rng(1).permutation(np.arange(1.0, 101.0)))
    assert lb.cvar(values) == pytest.approx(98.0)  # mean of 96..100
    assert lb.cvar([3.0]) == 3.0 and lb.cvar([]) is None
    assert lb.cvar(list(range(1, 41))) == 39.5  # ceil(0.05 x 40) = 2 worst: 39, 40


def test_the_front_of_a_hand_made_case():
    points = [(1, 5), (2, 3), (3, 4), (4, 1), (5, 5), (2, 3), None, (4, 1.5), (0.5, 9)]
    #         front   front   by (2,3) front   no      front  no    by (4,1)  front
    assert sweep.non_dominated(points) == [True, True, False, True, False, True, False, False,
                                           True]
    assert sweep.non_dominated([(1, None), (2, 2)]) == [False, True]


def _row(ee=None, aborted=False):
    return {"metrics": {} if ee is None else {"end_effector.rms_error_m": ee},
            "aborted": {"kind": "hd_overload", "detail": ""} if aborted else None, "events": []}


def test_failure_is_an_abort_or_an_error_above_the_threshold():
    assert lb.failed(_row(aborted=True), 1e-4)
    assert lb.failed(_row(2e-4), 1e-4)
    assert not lb.failed(_row(1e-4), 1e-4)  # at the threshold: not above it
    assert not lb.failed(_row(0.5e-4), 1e-4)


def test_paired_wins_count_an_abort_as_a_loss():
    mine = [_row(1.0), _row(3.0), _row(aborted=True), _row(2.0), _row(aborted=True), _row(4.0)]
    ref = [_row(2.0), _row(1.0), _row(5.0), _row(aborted=True), _row(aborted=True), _row(4.0)]
    p = lb.paired(mine, ref)
    assert p["plants"] == 6
    assert p["wins"]["count"] == 2 and p["reference_wins"]["count"] == 2  # 2 ties
    assert p["wins"]["ci95"] == list(lb.clopper_pearson(2, 6))


# --------------------------------------------------------------------------- studies
def test_compare_runs_every_law_on_the_nominal_and_the_drawn_plants(cfg_a, cfg_b):
    study = lb.CompareSpec.from_arguments([cfg_a, cfg_b], samples=3, seed=5, duration=0.1)
    spec, tasks = study.study()
    assert study.laws == studies.available_laws() and study.reference == "smc"
    cells = [t.cells for t in tasks]
    assert len(cells) == 2 * 4 * len(study.laws)
    for cfg in (cfg_a, cfg_b):
        for law in study.laws:
            nominal = [t for t in tasks if t.cells == (cfg.name, "nominal", law)]
            assert len(nominal) == 1 and nominal[0].run[3] == cfg  # the catalogue's plant
            for i in range(3):
                (t,) = [t for t in tasks if t.cells == (cfg.name, i, law)]
                plant, values = mc.draw_plant(cfg, mc.sample_seed(5, i), 0.2)
                assert t.run[2] == mc.sample_seed(5, i)
                assert t.run[3] == plant and t.run[5] == values  # montecarlo's draws, paired
    assert spec.columns[:4] == ["config", "sample", "law", "seed"]


def test_sweep_sets_or_scales_the_gain_on_the_drawn_plants(cfg_a):
    study = sweep.SweepSpec.from_arguments(
        [cfg_a], "smc", scale=["gain_nm"], grid=[1, 2.5], others=["insmc"], samples=2, seed=3
    )
    _, tasks = study.study()
    assert [t.cells[1:3] for t in tasks] == [("smc", "1")] * 2 + [("smc", "2.5")] * 2 + [
        ("insmc", "catalogue")] * 2
    for t in tasks:
        i = t.cells[3]
        drawn, values = mc.draw_plant(cfg_a, mc.sample_seed(3, i), 0.2)
        plant = t.run[3]
        assert t.run[5] == values
        f = {"1": 1.0, "2.5": 2.5, "catalogue": 1.0}[t.cells[2]]
        for m0, m in zip(cfg_a.modules, plant.modules):
            g, g0 = m.gains["smc"], m0.gains["smc"]
            assert g["gain_nm"] == pytest.approx(g0["gain_nm"] * f, rel=1e-15)
            assert g["lambda"] == g0["lambda"] and m.gains["insmc"] == m0.gains["insmc"]
        assert [m.harmonic_drive for m in plant.modules] == [
            m.harmonic_drive for m in drawn.modules]
    study = sweep.SweepSpec.from_arguments([cfg_a], "insmc", gain="vgsta.kappa3", grid=[0.5],
                                           samples=1)
    (t,) = study.study()[1]
    assert all(m.gains["insmc"]["vgsta.kappa3"] == 0.5 for m in t.run[3].modules)
    pairs = zip(t.run[3].modules, cfg_a.modules)
    assert all(m.gains["smc"] == m0.gains["smc"] for m, m0 in pairs)


def test_records_read_back_as_the_same_row(cfg_a):
    spec = studies.StudySpec({"x": 1}, ("sample", "law"), ("p",),
                             ("end_effector.rms_error_m", "q"))
    task = studies.Task((3, "smc"), ())
    ev = [{"t": 0.12345678, "kind": "torque_limit", "module": "joint1", "count": 3},
          {"t": 1.5, "kind": "hd_overload", "module": "joint2", "count": 1}]
    row = {"seed": 2**63 + 5, "params": {"p": 0.1 + 0.2}, "metrics": {"q": 1 / 3},
           "steps": 12, "aborted": {"kind": "hd_overload", "detail": "a, \"quoted\"\nline"},
           "events": ev}
    rec = studies.record(spec, task, row)
    line = studies.runs_csv_text(spec, [rec]).splitlines()[2]
    back = studies.parse_record(spec, next(csv.reader([line])))
    assert back["sample"] == 3 and back["law"] == "smc" and back["seed"] == 2**63 + 5
    assert back["params"] == {"p": 0.1 + 0.2} and back["metrics"] == {"q": 1 / 3}
    assert back["aborted"] == {"kind": "hd_overload", "detail": 'a, "quoted" line'}
    assert [(e["kind"], e["module"], e["count"]) for e in back["events"]] == [
        ("torque_limit", "joint1", 3), ("hd_overload", "joint2", 1)]
    assert studies.record(spec, task, back) == rec  # the cells are the row


SMALL = ["--configs", "a", "--samples", "2", "--duration", "0.2", "--seed", "4"]


def test_outputs_are_the_same_bytes_on_one_job_two_jobs_and_a_dask_cluster(tmp_path):
    runs = {
        "j1": _run("compare", tmp_path / "j1", *SMALL, "--jobs", "1"),
        "j2": _run("compare", tmp_path / "j2", *SMALL, "--jobs", "2"),
        "dask": _run("compare", tmp_path / "dask", *SMALL, "--scheduler", "local:2"),
    }
    for name, r in runs.items():
        assert r.returncode == 0, (name, r.stderr)
        assert r.stderr == ""  # no progress bar off a terminal, no cluster logs
    assert "dask LocalCluster of 2 workers" in runs["dask"].stdout
    for f in ("runs.csv", "summary.json"):
        ref = (tmp_path / "j1" / f).read_bytes()
        assert ref == (tmp_path / "j2" / f).read_bytes() == (tmp_path / "dask" / f).read_bytes()
    params, rows = _csv_rows(tmp_path / "j1" / "runs.csv")
    assert params["samples"] == 2 and params["seed"] == 4 and params["study"] == "compare"
    laws = list(studies.available_laws())
    assert [(r["sample"], r["law"]) for r in rows] == [
        (s, law) for s in ("nominal", "0", "1") for law in laws]
    summary = json.loads((tmp_path / "j1" / "summary.json").read_text())
    for law in laws:
        ee = [float(r["end_effector.rms_error_m"]) for r in rows
              if r["law"] == law and r["sample"] != "nominal"]
        d = summary["configs"]["A"]["laws"][law]
        assert d["end_effector_rms_m"]["median"] == float(np.median(ee))
        k = sum(e > 0.15e-3 for e in ee)
        assert d["failure"]["count"] == k and d["failure"]["ci95"] == list(
            lb.clopper_pearson(k, 2))
    for f in ("leaderboard.md", "timing.json", "fig_leaderboard.png"):
        assert (tmp_path / "j1" / f).stat().st_size > 0


def _data_rows(path: Path) -> int:
    try:
        return max(0, path.read_text().count("\n") - 2)
    except FileNotFoundError:
        return 0


def test_a_study_killed_midway_keeps_its_runs_and_resume_finishes_it(tmp_path):
    args = ["--configs", "a", "--samples", "5", "--duration", "2", "--seed", "9", "--jobs", "1",
            "--laws", "smc", "insmc"]
    whole = _run("compare", tmp_path / "whole", *args)
    assert whole.returncode == 0, whole.stderr
    total = _data_rows(tmp_path / "whole" / "runs.csv")
    assert total == 6 * 2

    out = tmp_path / "cut"
    cmd = [sys.executable, "-m", "reconfig_insmc.cli", "compare", *args, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while _data_rows(out / "runs.csv") < 3 and time.monotonic() < deadline:
            assert proc.poll() is None, "the study ended before it could be killed"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(30)
    kept = _data_rows(out / "runs.csv")
    assert 3 <= kept < total
    assert not (out / "summary.json").exists()
    with open(out / "runs.csv", "a") as fh:
        fh.write("A,4,sm")  # as if the kill had come in the middle of a row
    again = _run("compare", out, *args)
    assert again.returncode == 2 and "--resume" in again.stderr  # not silently overwritten
    assert len(again.stderr.splitlines()) == 1

    other = _run("compare", out, *args, "--samples", "6", "--resume")
    assert other.returncode == 2 and len(other.stderr.splitlines()) == 1
    assert other.stderr.startswith("error: ") and "samples 5 there, 6 here" in other.stderr

    with open(out / "runs.csv", "a") as fh:
        fh.write("A,4,sm")  # the refused calls dropped it; again, for the resume
    assert (out / "runs.csv.unfinished").exists()
    resumed = _run("compare", out, *args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    m = re.search(r"(\d+) runs here \((\d+) before\)", resumed.stdout)
    assert m and int(m[2]) == kept and int(m[1]) == total - kept  # nothing done twice
    for f in ("runs.csv", "summary.json"):
        assert (out / f).read_bytes() == (tmp_path / "whole" / f).read_bytes()
    assert not (out / "runs.csv.unfinished").exists()


def test_montecarlo_runs_on_the_engine_and_resumes(tmp_path, cfg_a):
    two = ("smc", "insmc")
    res = mc.run_montecarlo(cfg_a, 2, seed=1, jobs=1, duration=0.05, out=tmp_path,
                            controllers=two)
    text = (tmp_path / "runs.csv").read_text()
    lines = text.splitlines()
    assert json.loads(lines[0].split(" ", 2)[2])["study"] == "montecarlo"
    assert len(lines) == 2 + 4
    (tmp_path / "runs.csv").write_text("\n".join(lines[:3]) + "\n")  # one run kept
    calls = []
    again = mc.run_montecarlo(cfg_a, 2, seed=1, jobs=1, duration=0.05, out=tmp_path,
                              resume=True, progress=lambda *a: calls.append(a[:2]),
                              controllers=two)
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert again["records"] == res["records"] and again["summary"] == res["summary"]


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "argv",
    [
        ["compare", "--laws", "nosuch"],
        ["compare", "--laws", "insmc", "--reference", "smc"],
        ["compare", "--configs", "nosuch"],
        ["compare", "--samples", "0"],
        ["compare", "--failure-threshold-mm", "0"],
        ["compare", "--jobs", "2", "--scheduler", "local:2"],
        ["compare", "--scheduler", "local:0"],
        ["compare", "--scheduler", "not an address"],
        ["compare", "--resume"],
        ["compare", "--configs", "a", "a"],
        ["sweep", "--law", "smc", "--grid", "1"],
        ["sweep", "--law", "smc", "--gain", "nosuch", "--grid", "1"],
        ["sweep", "--law", "nosuch", "--gain", "gain_nm", "--grid", "1"],
        ["sweep", "--law", "smc", "--gain", "gain_nm", "--scale", "lam", "--grid", "1"],
        ["sweep", "--law", "smc", "--gain", "gain_nm", "--grid", "-1"],
        ["sweep", "--law", "smc", "--scale", "gain_nm", "--grid", "0"],
        ["sweep", "--law", "smc", "--scale", "gain_nm", "--grid", "1", "1"],
        ["sweep", "--law", "smc", "--scale", "gain_nm", "--grid", "nan"],
        ["sweep", "--law", "smc", "--scale", "gain_nm", "--grid", "x"],
        ["sweep", "--law", "smc", "--scale", "gain_nm", "--grid", "1", "--others", "smc"],
        ["sweep", "--law", "insmc", "--gain", "rho_n", "--grid", "1"],
        ["montecarlo", "--config", "a", "--resume"],
        ["montecarlo", "--config", "a", "--scheduler", "local:x"],
    ],
)
def test_bad_arguments_give_one_error_line_and_exit_2(argv, tmp_path, capsys):
    rc = _cli([*argv, "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert rc == 2, err
    assert out == ""
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert not (tmp_path / "out" / "runs.csv").exists()


def test_scheduler_without_dask_says_what_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed: ImportError
    rc = _cli(["compare", "--configs", "a", "--samples", "1", "--duration", "0.01",
               "--scheduler", "local:1", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert len(err.splitlines()) == 1 and "pip install 'reconfig_insmc[distributed]'" in err


def test_sweep_writes_the_points_and_fronts_its_runs_give(tmp_path):
    r = _run("sweep", tmp_path, "--configs", "a", "--law", "smc", "--scale", "gain_nm",
             "--grid", "1", "2", "--others", "insmc", "--samples", "3", "--duration", "0.2",
             "--jobs", "2")
    assert r.returncode == 0, r.stderr
    params, rows = _csv_rows(tmp_path / "runs.csv")
    assert params["study"] == "sweep" and params["grid"] == [1.0, 2.0]
    assert [(x["law"], x["point"], x["sample"]) for x in rows] == [
        (law, p, str(i)) for law, p in (("smc", "1"), ("smc", "2"), ("insmc", "catalogue"))
        for i in range(3)]
    summary = json.loads((tmp_path / "summary.json").read_text())
    pts = summary["configs"]["A"]["points"]
    expected = [("smc", "1"), ("smc", "2"), ("insmc", "catalogue")]
    assert [(p["law"], p["point"]) for p in pts] == expected
    xy = {}
    for p in pts:
        mine = [x for x in rows if (x["law"], x["point"]) == (p["law"], p["point"])]
        ee = [float(x["end_effector.rms_error_m"]) for x in mine]
        tv = [float(x["joints.joint1.torque_tv_nm_per_s"]) + float(
            x["joints.joint2.torque_tv_nm_per_s"]) for x in mine]
        assert p["end_effector_rms_m"]["median"] == float(np.median(ee))
        assert p["torque_tv"]["median"] == pytest.approx(float(np.median(tv)), rel=1e-12)
        xy[p["point"]] = (float(np.median(ee)), float(np.median(tv)))
    # the front by hand: a point is off it when another is no worse on both and better on one
    for p in pts:
        a = xy[p["point"]]
        beaten = any(b[0] <= a[0] and b[1] <= a[1] and b != a for b in xy.values())
        assert p["front"]["torque_tv.median"] == (not beaten)
    assert (tmp_path / "fig_tradeoff.png").read_bytes().startswith(b"\x89PNG")


def test_a_samples_seed_is_the_spawned_child_of_its_index():
    children = np.random.SeedSequence(7).spawn(6)
    for i, child in enumerate(children):
        assert mc.sample_seed(7, i) == int(child.generate_state(1, dtype=np.uint64)[0])


def test_ctrl_c_stops_the_pool_and_keeps_the_finished_runs(tmp_path):
    args = ["--configs", "a", "--samples", "6", "--duration", "5", "--jobs", "2", "--laws",
            "smc", "insmc"]
    cmd = [sys.executable, "-m", "reconfig_insmc.cli", "compare", *args, "--out", str(tmp_path)]
    proc = subprocess.Popen(  # SIGINT as a terminal's Ctrl-C gives it (not ignored)
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while _data_rows(tmp_path / "runs.csv") < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, "the study ended before it could be interrupted"
            time.sleep(0.02)
        workers = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                                 text=True).stdout.split()
        assert workers  # the pool's processes
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert proc.returncode == 130, err
    kept = _data_rows(tmp_path / "runs.csv")
    assert f"interrupted: {kept} of 14 runs kept" in err and "--resume" in err
    assert "Traceback" not in err
    deadline = time.monotonic() + 20
    while [w for w in workers if Path(f"/proc/{w}").exists()] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if Path(f"/proc/{w}").exists()]  # every process stopped
    resumed = _run("compare", tmp_path, *args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert f"({kept} before)" in resumed.stdout and _data_rows(tmp_path / "runs.csv") == 14
