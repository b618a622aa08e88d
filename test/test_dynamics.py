"""
The multibody plant against independent references.

A closed-form 2-link arm, eq. (1)'s rotor coupling, conservation of energy, the constraint and
its KKT system; the simulation's shared references.
"""

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from conftest import frictionless, replace_modules as conftest_replace_modules
from reconfig_insmc.core.arm import build_arm_model
from reconfig_insmc.core.plant import Plant
from reconfig_insmc.core.simulation import (
    ClosedLoop,
    ReferenceTrack,
    SimulationCore,
    clear_shared_tracks,
    reference_key,
    simulate,
)
from reconfig_insmc.core.trajectory import ReferenceGenerator


def planar_2link(cfg, q, dq):
    """Textbook planar 2R arm (Spong, Hutchinson & Vidyasagar, ch. 7): M, C dq, g."""
    m1, m2 = (m.link_mass for m in cfg.modules)
    l1 = cfg.modules[0].flange_xyz[0]
    c1, c2 = cfg.modules[0].link_com[0], cfg.modules[1].link_com[0]
    I1, I2 = cfg.modules[0].link_inertia[2], cfg.modules[1].link_inertia[2]  # izz about the COM
    g0 = 9.81
    cq2, sq2 = math.cos(q[1]), math.sin(q[1])
    M = np.array(
        [
            [
                I1 + I2 + m1 * c1**2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * cq2),
                I2 + m2 * (c2**2 + l1 * c2 * cq2),
            ],
            [I2 + m2 * (c2**2 + l1 * c2 * cq2), I2 + m2 * c2**2],
        ]
    )
    h = -m2 * l1 * c2 * sq2
    Cdq = np.array([h * dq[1] * (2 * dq[0] + dq[1]), -h * dq[0] ** 2])
    g = np.array(
        [
            (m1 * c1 + m2 * l1) * g0 * math.cos(q[0]) + m2 * c2 * g0 * math.cos(q[0] + q[1]),
            m2 * c2 * g0 * math.cos(q[0] + q[1]),
        ]
    )
    return M, Cdq, g


@pytest.mark.parametrize(
    "q,dq", [((0.3, -0.7), (0.4, -1.1)), ((-1.2, 1.6), (0.0, 0.5)), ((2.0, 0.1), (-0.8, 0.3))]
)
def test_rigid_links_match_the_closed_form_2link_arm(cfg_a, q, dq):
    arm = build_arm_model(cfg_a, with_rotors=False)
    model, data = arm.model, arm.model.createData()
    q, dq = np.array(q), np.array(dq)
    M_ref, Cdq_ref, g_ref = planar_2link(cfg_a, q, dq)
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(M, M_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(
        pin.computeGeneralizedGravity(model, data, q), g_ref, rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(
        pin.nonLinearEffects(model, data, q, dq) - g_ref, Cdq_ref, rtol=1e-12, atol=1e-12
    )


def test_rotor_coupling_is_eq1(cfg_a, cfg_b):
    """
    Check M[rotor_i, link_j] = I_mi z_mi . z_thetaj for j < i (eq. 1), 0 for j >= i.

    And M[rotor_i, rotor_i] = I_mi.
    """
    for cfg, z_dot in ((cfg_a, 1.0), (cfg_b, 0.0)):  # A: parallel axes; B: perpendicular axes
        arm = build_arm_model(cfg)
        data = arm.model.createData()
        q = np.array([0.3, 0.2, -0.5, 1.0])
        M = pin.crba(arm.model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        (l1, l2), (r1, r2) = arm.link_q, arm.rotor_q
        Im1, Im2 = cfg.modules[0].rotor_inertia, cfg.modules[1].rotor_inertia
        assert M[r1, r1] == pytest.approx(Im1, rel=1e-12)
        assert M[r2, r2] == pytest.approx(Im2, rel=1e-12)
        assert M[r2, l1] == pytest.approx(Im2 * z_dot, abs=1e-15)
        assert M[r1, l1] == 0.0 and M[r1, l2] == 0.0 and M[r2, l2] == 0.0 and M[r1, r2] == 0.0


def _energy_drift(cfg, seconds, substeps=None, friction=False):
    """Largest |E(t) - E(0)| (J) of the unforced, unconstrained arm falling, twisted."""
    cfg = cfg if friction else frictionless(cfg)
    if substeps:
        cfg = dataclasses.replace(
            cfg,
            simulation=dataclasses.replace(
                cfg.simulation, plant_step=cfg.simulation.control_period / substeps
            ),
        )
    plant = Plant(cfg, constrained=False)
    plant.set_state([0.4, -0.8], [0.3, -0.6], [100 * 0.401, 100 * -0.799], [100 * 0.5, 100 * -0.2])
    E = [plant.energy()]
    h = cfg.simulation.control_period
    for k in range(int(round(seconds / h))):
        plant.advance([0.0, 0.0], k * h, (k + 1) * h)
        E.append(plant.energy())
    return np.array(E)


def test_energy_is_conserved_without_control_friction_and_constraint(cfg_a, cfg_b):
    for cfg in (cfg_a, cfg_b):
        E = _energy_drift(cfg, 0.3)
        # the arm falls freely and ~1 J is exchanged between gravity, links, rotors and drives
        # (the drives oscillate at 50-90 Hz); at the configured 0.5 ms step RK4 loses < 1e-4 J
        assert np.max(np.abs(E - E[0])) < 1e-4, cfg.name


def test_energy_error_is_fourth_order_in_the_plant_step(cfg_a):
    errs = [
        np.max(np.abs(_energy_drift(cfg_a, 0.2, n) - _energy_drift(cfg_a, 0.2, n)[0]))
        for n in (4, 8)
    ]
    assert errs[1] < errs[0] / 8.0  # RK4: 16x for a halved step


def test_friction_dissipates_energy(cfg_a):
    E = _energy_drift(cfg_a, 0.3, friction=True)
    assert E[-1] < E[0] - 1e-3
    assert np.all(np.diff(E) < 1e-9)


@pytest.mark.parametrize("name", ["A", "B"])
def test_constraint_violation_stays_below_1um(cfg_a, cfg_b, name):
    cfg = {"A": cfg_a, "B": cfg_b}[name]
    arrays, events, counters = simulate(cfg, "insmc", 2.0)
    assert counters["aborted"] is None
    assert np.max(np.abs(arrays["phi"])) < 1e-6
    assert np.max(np.abs(arrays["dphi"])) < 1e-5
    # the wall really pushes: the multiplier is not trivially zero
    assert np.sqrt(np.mean(arrays["lambda"] ** 2)) > 0.1


def test_constrained_accelerations_solve_the_kkt_system(cfg_a, cfg_b):
    """
    Check the plant's (a, lambda) against the KKT system, solved densely with CRBA + RNEA.

    [M -Jn^T; Jn 0][a; lambda] = [tau - nle; target - Jdot v]; the plant solves it with one
    Cholesky factorization (Pinocchio's constrained forwardDynamics).
    """
    for cfg in (cfg_a, cfg_b):
        plant = Plant(cfg)
        rng = np.random.default_rng(3)
        x = np.concatenate(
            [
                rng.uniform(-1, 1, plant.nq) * [0.5, 40, 0.5, 40][: plant.nq],
                rng.uniform(-1, 1, plant.nq) * [0.5, 50, 0.5, 50][: plant.nq],
            ]
        )
        x[plant.arm.rotor_q] = 100 * x[plant.arm.link_q] + 0.05
        t, tau = 0.37, [0.1, -0.05]
        a, lam, _ = plant.accelerations(t, x, tau)
        q, v = x[:plant.nq], x[plant.nq:]
        model, data = plant.model, plant.model.createData()
        gen, _ = plant._forces(q, v, tau)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.rnea(model, data, q, v, np.zeros(plant.nq))
        J = pin.computeFrameJacobian(model, data, q, plant.arm.ee_frame, pin.LOCAL_WORLD_ALIGNED)[
            :3
        ]
        n = np.asarray(cfg.constraint.normal)
        Jn = n @ J
        pin.forwardKinematics(model, data, q, v, np.zeros(plant.nq))
        jdv = (
            n
            @ pin.getFrameClassicalAcceleration(
                model, data, plant.arm.ee_frame, pin.LOCAL_WORLD_ALIGNED
            ).linear
        )
        d, dd, ddd = cfg.constraint.wall(t)
        pin.framesForwardKinematics(model, data, q)
        phi = n @ data.oMf[plant.arm.ee_frame].translation - d
        dphi = Jn @ v - dd
        target = (
            ddd
            - 2 * cfg.constraint.baumgarte_alpha * dphi
            - cfg.constraint.baumgarte_beta**2 * phi
        )
        K = np.block([[M, -Jn[:, None]], [Jn[None, :], np.zeros((1, 1))]])
        sol = np.linalg.solve(K, np.concatenate([gen - nle, [target - jdv]]))
        np.testing.assert_allclose(a, sol[:-1], rtol=1e-9, atol=1e-9 * np.max(np.abs(sol[:-1])))
        assert lam == pytest.approx(sol[-1], rel=1e-9)


def test_the_step_reports_the_kinematics_at_its_start(cfg_a, cfg_b):
    """Check a step's p_ee, phi, phi' (from its first RK4 stage) against a separate FK at t0."""
    for cfg in (cfg_a, cfg_b):
        core = SimulationCore(cfg)
        plant, h = core.plant, cfg.simulation.control_period
        rng = np.random.default_rng(5)
        for k in range(30):
            plant.x = plant.x + np.concatenate([np.zeros(plant.nq), rng.normal(0, 0.05, plant.nq)])
            plant.t = k * h
            ee, phi, dphi = plant.kinematics()  # computeFrameJacobian at the state of t0
            s = plant.step(rng.uniform(-0.2, 0.2, cfg.n), k * h, (k + 1) * h)
            np.testing.assert_allclose(s.ee, ee, rtol=0, atol=1e-15)
            assert s.phi == pytest.approx(phi, abs=1e-15)
            assert s.dphi == pytest.approx(dphi, rel=1e-12, abs=1e-15)
        assert abs(s.dphi) > 1e-3  # the velocity kicks really move the end effector off the wall


def test_shared_references_are_those_of_a_fresh_generator(cfg_a, cfg_b):
    """
    Runs of one arm and task in a process share their inverse kinematics (ReferenceTrack).

    The rows are bit for bit the sequence a fresh ReferenceGenerator gives; repeated runs and a
    SimulationCore stepped by hand (as the ROS simulator steps it) are bit for bit equal; the
    kinematics and the task key the shared rows, the masses and drives do not.
    """
    clear_shared_tracks()
    h = cfg_a.simulation.control_period
    first, _, _ = simulate(cfg_a, "insmc", 0.3)
    again, _, _ = simulate(cfg_a, "insmc", 0.4)  # rows 0..299 shared, 300..399 computed
    for key in first:
        np.testing.assert_array_equal(first[key], again[key][:300], err_msg=key)
    track = ReferenceTrack(cfg_a)  # a fresh track of its own
    gen = ReferenceGenerator(cfg_a)  # and the exact IK at every step
    for k in range(400):
        yr, dyr, ddyr, ee_ref, _ = track.row(k)
        np.testing.assert_array_equal(again["q_ref"][k], yr)
        np.testing.assert_array_equal(again["ddq_ref"][k], ddyr)
        np.testing.assert_array_equal(again["ee_ref"][k], ee_ref)
        np.testing.assert_array_equal(ee_ref, gen.end_effector(yr))
        np.testing.assert_allclose(yr, gen(k * h)[0], rtol=0, atol=1e-12)
    loop = ClosedLoop(cfg_a, "insmc")  # its own track, like the ROS plant simulator's core
    for k in range(400):
        t, meas, refs = loop.observe(k)
        u = [c.step(m, r, t) for c, m, r in zip(loop.controllers, meas, refs)]
        row = loop.apply(k, u, meas)
        assert list(row["q"]) == list(again["q"][k]) and row["lambda"] == again["lambda"][k]
    heavier = conftest_replace_modules(cfg_a, link_mass=3.0)
    assert reference_key(heavier) == reference_key(cfg_a)
    assert reference_key(cfg_b) != reference_key(cfg_a)
    longer = conftest_replace_modules(cfg_a, flange_xyz=(0.36, 0.0, 0.0))
    assert reference_key(longer) != reference_key(cfg_a)


def test_a_forgetting_core_keeps_a_bounded_window_of_the_same_references(cfg_a):
    """
    A core that forgets applied rows (the ROS simulator's) gives the same numbers, bit for bit.

    It keeps only the rows from the step being applied to the last one computed ahead, refuses a
    forgotten row by name, and a later shared track of the same arm starts afresh from row 0.
    """
    clear_shared_tracks()
    plain = SimulationCore(cfg_a)
    core = SimulationCore(cfg_a, share_reference=True, forget_reference=True)
    u = [0.0] * cfg_a.n
    lead = 50
    for k in range(300):
        _, m1, r1 = plain.observe(k)
        _, m2, r2 = core.observe(k)
        assert r1 == r2 and m1 == m2, k
        core.track.row(k + lead)  # computed ahead, as the chunks are
        row1, row2 = plain.apply(k, u, m1), core.apply(k, u, m2)
        assert row1["q"] == row2["q"] and row1["lambda"] == row2["lambda"], k
        assert len(core.track.rows) <= lead + 1 and core.track.base == k + 1
    with pytest.raises(ValueError, match="reference row 10 was not kept"):
        core.track.row(10)
    again = SimulationCore(cfg_a, share_reference=True)  # a new episode of the same arm
    assert again.track is not core.track and again.track.base == 0
    assert again.observe(0)[2] == plain_first_references(cfg_a)


def plain_first_references(cfg):
    """Return the references of step 0 from a core of its own."""
    return SimulationCore(cfg).observe(0)[2]
