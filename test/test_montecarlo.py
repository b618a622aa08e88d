"""Monte-Carlo over the true plant parameters: draws, pairing, reproducibility, aborts, CLI."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from reconfig_insmc.analysis import montecarlo as mc
from reconfig_insmc.analysis import studies
from reconfig_insmc.analysis.experiments import metrics_for
from reconfig_insmc.cli import main
from reconfig_insmc.core.config import config_dir
from reconfig_insmc.core.simulation import simulate

TRUE_VALUES = {
    "k_f0_nm_per_rad": lambda m: m.harmonic_drive.k_f0,
    "c_f_per_nm": lambda m: m.harmonic_drive.c_f,
    "k_w0_nm_per_rad": lambda m: m.harmonic_drive.k_w0,
    "c_w_per_nm": lambda m: m.harmonic_drive.c_w,
    "kinematic_error_rad": lambda m: m.harmonic_drive.kinematic_error,
    "b_f_nms_per_rad": lambda m: m.friction.b_f,
    "f_c_nm": lambda m: m.friction.f_c,
    "f_s_nm": lambda m: m.friction.f_s,
    "f_tau_s2_per_rad2": lambda m: m.friction.f_tau,
    "f_theta_nm": lambda m: m.friction.f_theta,
    "rotor_inertia_kgm2": lambda m: m.rotor_inertia,
    "rotor_transverse_inertia_kgm2": lambda m: m.rotor_transverse_inertia,
    "link_mass_kg": lambda m: m.link_mass,
    "link_ixx_kgm2": lambda m: m.link_inertia[0],
    "link_iyy_kgm2": lambda m: m.link_inertia[1],
    "link_izz_kgm2": lambda m: m.link_inertia[2],
}


def _cli(argv):
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def _montecarlo(out: Path, *args) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "reconfig_insmc.cli", "montecarlo", *args, "--out", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        assert fh.readline().startswith("# reconfig_insmc.study/1 {")  # the study's parameters
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("spread", [0.2, 0.6])
def test_draws_stay_in_their_interval_and_leave_the_controllers_nominal(cfg_a, spread):
    seen = {}
    for i in range(20):
        drawn, values = mc.draw_plant(cfg_a, mc.sample_seed(7, i), spread)
        assert [m.name for m in drawn.modules] == [m.name for m in cfg_a.modules]
        for m0, m in zip(cfg_a.modules, drawn.modules):
            assert m.nominal == m0.nominal and m.gains == m0.gains
            assert m.torque_limit == m0.torque_limit and m.gear_ratio == m0.gear_ratio
            for key, true in TRUE_VALUES.items():
                x = values[f"{m.name}.{key}"]
                assert x == pytest.approx(true(m), rel=1e-12)  # the column is what the plant gets
                assert true(m0) * (1 - spread) <= x <= true(m0) * (1 + spread)
                seen.setdefault((m.name, key), set()).add(x)
            # one factor for the rotor: its axial/transverse ratio (a disc's 2) is kept
            assert m.rotor_inertia / m.rotor_transverse_inertia == pytest.approx(
                m0.rotor_inertia / m0.rotor_transverse_inertia
            )
            ixx, iyy, izz, ixy, ixz, iyz = m.link_inertia
            eig = sorted(np.linalg.eigvalsh([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
            assert eig[0] > 0 and eig[2] <= eig[0] + eig[1] + 1e-12
    assert all(len(v) == 20 for v in seen.values())  # every parameter is drawn, every time


def test_spread_zero_keeps_the_catalogue_plant(cfg_a):
    drawn, values = mc.draw_plant(cfg_a, 123, 0.0)
    assert drawn == cfg_a
    assert values["joint1.k_f0_nm_per_rad"] == cfg_a.modules[0].harmonic_drive.k_f0


def test_sample_seeds_depend_on_seed_and_sample_only():
    seeds = {mc.sample_seed(s, i) for s in (0, 1) for i in range(50)}
    assert len(seeds) == 100
    assert mc.sample_seed(5, 3) == int(
        np.random.SeedSequence(5, spawn_key=(3,)).generate_state(1, dtype=np.uint64)[0]
    )


def test_rows_are_the_plain_simulation_of_each_controller_at_spread_zero(cfg_a):
    res = mc.run_montecarlo(
        cfg_a, 1, spread=0.0, seed=3, jobs=1, duration=0.2, controllers=("smc", "insmc")
    )
    rows = res["rows"]
    assert [(r["sample"], r["controller"]) for r in rows] == [(0, "smc"), (0, "insmc")]
    for r in rows:
        arrays, events, _ = simulate(cfg_a, r["controller"], 0.2)
        m = metrics_for(cfg_a, r["controller"], arrays, [e.as_dict() for e in events], 0.2)
        assert r["metrics"] == mc.flatten_metrics(m)
        assert next(iter(r["metrics"])) == "end_effector.rms_error_m"
        assert r["steps"] == 200 and r["aborted"] is None
    assert rows[0]["metrics"] != rows[1]["metrics"]
    s = res["summary"]["controllers"]["insmc"]["metrics"]["end_effector.rms_error_m"]
    assert s["median"] == s["p5"] == s["p95"] == rows[1]["metrics"]["end_effector.rms_error_m"]


def _row(sample, controller, aborted=False, **metrics):
    ev = {"t": 0.01, "kind": "hd_overload", "module": "joint1", "detail": "x", "count": 1}
    return {
        "sample": sample,
        "controller": controller,
        "seed": sample,
        "params": {},
        "steps": 10 if aborted else 100,
        "sim_s": 0.1,
        "metrics": {} if aborted else metrics,
        "aborted": ev if aborted else None,
        "events": [ev] if aborted else [],
    }


def test_paired_fraction_counts_an_aborted_run_as_worse(cfg_a):
    rows = [
        _row(0, "smc", a=2.0, b=-1.0),
        _row(0, "insmc", a=1.0, b=3.0),  # lower a, higher |b|
        _row(1, "smc", aborted=True),
        _row(1, "insmc", a=5.0, b=5.0),  # SMC aborted: INSMC better on everything
        _row(2, "smc", a=9.0, b=9.0),
        _row(2, "insmc", aborted=True),  # INSMC aborted: worse on everything
        _row(3, "smc", aborted=True),
        _row(3, "insmc", aborted=True),  # both aborted: not counted
    ]
    s = mc.summarize(cfg_a, rows, samples=4, spread=0.2, seed=0, duration=1.0)
    assert s["paired"]["samples"] == 3
    frac = s["paired"]["insmc_better_fraction"]
    assert frac["a"] == 2 / 3 and frac["b"] == 1 / 3
    assert frac["end_effector.rms_error_m"] is None  # a column no run has
    smc = s["controllers"]["smc"]
    assert smc["runs"] == 4 and smc["completed"] == 2 and smc["aborted"] == {"hd_overload": 2}
    assert smc["metrics"]["a"]["median"] == 5.5
    assert smc["metrics"]["a"]["p5"] == pytest.approx(2.35)
    assert s["controllers"]["insmc"]["metrics"]["a"]["p95"] == pytest.approx(4.8)
    json.loads(studies.summary_json(s))  # valid JSON (no NaN)


def test_summary_is_the_same_bytes_with_one_or_two_jobs(tmp_path):
    args = ["--config", "a", "--samples", "3", "--spread", "0.3", "--seed", "11"]
    args += ["--duration", "0.3", "--controllers", "smc,insmc"]
    one = _montecarlo(tmp_path / "j1", *args, "--jobs", "1")
    two = _montecarlo(tmp_path / "j2", *args, "--jobs", "2")
    assert one.returncode == 0, one.stderr
    assert two.returncode == 0, two.stderr
    assert one.stderr == two.stderr == ""  # no progress bar off a terminal
    s1 = (tmp_path / "j1" / "summary.json").read_bytes()
    assert s1 == (tmp_path / "j2" / "summary.json").read_bytes()
    csv1 = (tmp_path / "j1" / "runs.csv").read_bytes()
    assert csv1 == (tmp_path / "j2" / "runs.csv").read_bytes()
    png = (tmp_path / "j2" / "fig5_montecarlo.png").read_bytes()
    assert png.startswith(b"\x89PNG")

    rows = _rows(tmp_path / "j1" / "runs.csv")
    header = list(rows[0])
    assert header[:3] == ["sample", "controller", "seed"]
    first_metric = header.index("end_effector.rms_error_m")
    assert all(h.startswith("joint") and ".joints" not in h for h in header[3:first_metric])
    assert header[-1] == "events" and "aborted" in header
    assert [(r["sample"], r["controller"]) for r in rows] == [
        (str(i), c) for i in range(3) for c in ("smc", "insmc")
    ]
    params = header[3:first_metric]
    for i in range(3):
        smc, ins = rows[2 * i], rows[2 * i + 1]
        assert smc["seed"] == ins["seed"] == str(mc.sample_seed(11, i))
        assert [smc[p] for p in params] == [ins[p] for p in params]  # paired: the same plant
    assert len({rows[2 * i]["joint1.k_f0_nm_per_rad"] for i in range(3)}) == 3

    summary = json.loads(s1)
    assert summary["samples"] == 3 and summary["seed"] == 11 and summary["spread"] == 0.3
    assert "wall" not in s1.decode() and "time_s" not in s1.decode()
    for c in ("smc", "insmc"):
        vals = [float(r["end_effector.rms_error_m"]) for r in rows if r["controller"] == c]
        q = summary["controllers"][c]["metrics"]["end_effector.rms_error_m"]
        assert q["median"] == float(np.median(vals))
        assert q["p5"] < q["median"] < q["p95"]
        assert summary["controllers"][c]["completed"] == 3
    key = "joints.joint2.torque_tv_nm_per_s"
    better = sum(float(rows[2 * i + 1][key]) < float(rows[2 * i][key]) for i in range(3))
    assert summary["paired"]["insmc_better_fraction"][key] == better / 3
    assert summary["paired"]["samples"] == 3
    assert "INSMC lower in" in one.stdout and "simulated s per wall s" in one.stdout


def _overloading_config(tmp_path: Path) -> Path:
    """Write configuration A with a shoulder rotor 1000 times too light: its drive overloads."""
    cat = yaml.safe_load((config_dir() / "modules.yaml").read_text())
    rotor = cat["module_types"]["hd25_shoulder"]["rotor"]
    rotor["inertia_kgm2"], rotor["transverse_inertia_kgm2"] = 1.2e-7, 0.6e-7
    (tmp_path / "modules.yaml").write_text(yaml.safe_dump(cat))
    arm = yaml.safe_load((config_dir() / "config_a.yaml").read_text())
    arm["controller"] = str(config_dir() / "controllers.yaml")
    (tmp_path / "arm.yaml").write_text(yaml.safe_dump(arm))
    return tmp_path / "arm.yaml"


def test_an_aborted_sample_is_a_row_with_its_event(tmp_path):
    path = _overloading_config(tmp_path)
    r = _montecarlo(
        tmp_path / "out", "--config", str(path), "--samples", "2", "--duration", "0.2",
        "--controllers", "smc,insmc",
    )
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    rows = _rows(tmp_path / "out" / "runs.csv")
    assert len(rows) == 4
    for row in rows:
        assert row["aborted"] == "hd_overload"
        assert "joint1" in row["abort_detail"] or "torsion" in row["abort_detail"]
        assert "hd_overload(joint1)@" in row["events"]
        assert row["end_effector.rms_error_m"] == ""
        assert 0 < int(row["steps"]) < 200
        assert float(row["joint1.rotor_inertia_kgm2"]) < 1.5e-7
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    for c in ("smc", "insmc"):
        assert s["controllers"][c]["completed"] == 0
        assert s["controllers"][c]["aborted"] == {"hd_overload": 2}
        assert s["controllers"][c]["samples_with_event"]["hd_overload"] == 2
    assert s["paired"]["samples"] == 0
    assert "hd_overload x2" in r.stdout
    assert (tmp_path / "out" / "fig5_montecarlo.png").stat().st_size > 0


def test_a_sample_the_model_cannot_start_is_a_row(cfg_a, monkeypatch):
    def broken(cfg, kind, duration, check_overruns=True):
        raise ArithmeticError("no initial state")

    monkeypatch.setattr(mc, "simulate", broken)
    row = mc.run_sample((0, "smc", 1, cfg_a, 0.2, {}))
    assert row["aborted"]["kind"] == "simulation_error"
    assert "ArithmeticError: no initial state" in row["aborted"]["detail"]
    assert row["metrics"] == {} and row["steps"] == 0


@pytest.mark.parametrize(
    "args",
    [
        ["--config", "a", "--samples", "0"],
        ["--config", "a", "--samples", "two"],
        ["--config", "a", "--spread", "-0.1"],
        ["--config", "a", "--spread", "1"],
        ["--config", "a", "--spread", "nan"],
        ["--config", "no_such_config"],
        ["--config", "a", "--duration", "0"],
        ["--config", "a", "--duration", "soon"],
        ["--config", "a", "--duration", "0.0001"],
        ["--config", "a", "--jobs", "0"],
        ["--config", "a", "--seed", "-1"],
    ],
)
def test_bad_arguments_give_one_error_line_and_exit_2(args, tmp_path, capsys):
    rc = _cli(["montecarlo", *args, "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert not (tmp_path / "out" / "runs.csv").exists()


def test_both_controllers_run_on_the_plant_of_their_row(cfg_a, monkeypatch):
    seen = []

    def recording(cfg, kind, duration, check_overruns=True):
        if duration == 0.01:  # the runs, not the two steps that name the metric columns
            seen.append((kind, cfg, check_overruns))
        return simulate(cfg, kind, duration, check_overruns=check_overruns)

    monkeypatch.setattr(mc, "simulate", recording)
    calls = []
    res = mc.run_montecarlo(
        cfg_a,
        2,
        spread=0.2,
        seed=4,
        jobs=1,
        duration=0.01,
        progress=lambda *a: calls.append(a),
        controllers=("smc", "insmc"),
    )
    assert [c[:2] for c in calls] == [(0, 4), (1, 4), (2, 4), (3, 4), (4, 4)]
    assert calls[-1][2] == pytest.approx(4 * 0.01) == res["sim_s"]
    assert sorted(k for k, _, _ in seen) == ["insmc", "insmc", "smc", "smc"]
    assert not any(check for _, _, check in seen)  # a study's rows: no timing in them
    plants = [cfg for _, cfg, _ in seen]
    for i in range(2):
        plant, params = mc.draw_plant(cfg_a, mc.sample_seed(4, i), 0.2)
        assert plants.count(plant) == 2  # SMC and INSMC, on the same drawn plant
        assert all(r["params"] == params for r in res["rows"] if r["sample"] == i)
    assert plants[0] != plants[2]
