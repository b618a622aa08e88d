"""
The plant's compiled kernel (plant_kernel) against an independent oracle, and its cache.

The forces (eq. (2), eq. (3), the ripple) are the laws' Python functions compiled: the oracle
(``test/_oracle_plant.py``) calls the same functions uncompiled, so the two agree bit for bit.
The accelerations are computed differently: the oracle calls Pinocchio's frame functions and
its constrained ``forwardDynamics``, the kernel solves the same system itself from
``computeAllTerms``'s data (``plant_kernel.acceleration``), so they agree to round-off, and the
closed loop, which amplifies round-off, to a tolerance over a short run.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from _oracle_plant import OraclePlant
from reconfig_insmc.core import plant_kernel as kn
from reconfig_insmc.core import harmonic_drive as hd_module, simulation
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.harmonic_drive import TrueDrive
from reconfig_insmc.core.plant import Plant, SimulationAborted
from reconfig_insmc.core.simulation import clear_shared_tracks, simulate


def test_the_cache_directory_follows_the_source_of_every_compiled_law(monkeypatch):
    """
    An edit of any law the kernel compiles, in its own module, names another cache directory.

    numba's own cache checks only the file of the function it compiles; the kernel's
    directory is named by a digest of every compiled source, so an edit of eq. (2) or (3)
    can never run from a stale cache.
    """
    here = kn.cache_directory()
    assert here == kn.CACHE and here.name.startswith("numba-")
    real = kn.inspect.getsource
    for law in kn._CALLEES + kn._LAWS:
        monkeypatch.setattr(
            kn.inspect, "getsource", lambda fn, law=law: real(fn) + ("#" if fn is law else "")
        )
        assert kn.cache_directory() != here, law.__name__
    monkeypatch.setattr(kn.inspect, "getsource", real)
    assert kn.cache_directory() == here


def test_the_loops_cache_follows_the_laws_and_both_files(monkeypatch):
    """
    The loop kernel's directory changes with a controller's step, the plant's alone does not.

    Its compiled loop calls the laws' step functions and the plant's period, so its digest
    covers both files and every law either compiles; the plant's cache stays valid across an
    edit of a controller (the mutation check's controller mutants recompile only the loop).
    """
    from reconfig_insmc.core import controllers, loop_kernel as lk

    def loop_dir():
        return kn.cache_directory((Path(lk.__file__),), lk.LAW_CALLEES + lk.LAW_STEPS, "loop")

    here, plant = loop_dir(), kn.cache_directory()
    assert here == lk.CACHE and here.name.startswith("loop-") and here != plant
    real = kn.inspect.getsource
    for law in lk.LAW_CALLEES + lk.LAW_STEPS + kn._LAWS:
        monkeypatch.setattr(
            kn.inspect, "getsource", lambda fn, law=law: real(fn) + ("#" if fn is law else "")
        )
        assert loop_dir() != here, law.__name__
        assert (kn.cache_directory() == plant) == (law not in kn._LAWS), law.__name__
    monkeypatch.setattr(kn.inspect, "getsource", real)
    assert {lk._smc.py_func, lk._insmc.py_func} == set(lk.LAW_STEPS)
    assert lk.LAW_STEPS == (controllers.smc_law, controllers.insmc_law)
    assert kn._drive_root.py_func.__module__ == "reconfig_insmc.core.harmonic_drive"
    assert kn._wall.py_func.__module__ == "reconfig_insmc.core.config"


def _variant(cfg, variant):
    """Return cfg with one friction form or the ripple changed (each form of the kernel)."""
    change = {
        "shipped": None,
        "no_position_term": ("friction", {"f_theta": 0.0}),
        "true_sign": ("friction", {"sign_velocity": 0.0}),
        "true_sign_no_position_term": ("friction", {"sign_velocity": 0.0, "f_theta": 0.0}),
        "no_ripple": ("harmonic_drive", {"kinematic_error": 0.0}),
    }[variant]
    if change is None:
        return cfg
    key, values = change
    mods = tuple(
        dataclasses.replace(m, **{key: dataclasses.replace(getattr(m, key), **values)})
        for m in cfg.modules
    )
    return dataclasses.replace(cfg, modules=mods)


def _states(plant, rng, n):
    """Random states and commands: torsions up to 2 mrad (jumps: the safeguarded iteration)."""
    gam = np.array(plant.gamma)
    for k in range(n):
        q = rng.uniform(-1.5, 1.5, plant.n)
        dq = rng.uniform(-1.0, 1.0, plant.n)
        torsion = rng.uniform(-2e-3, 2e-3, plant.n) * (k % 3 != 0) + 1e-7 * (k % 3 == 0)
        w = np.where(rng.uniform(size=plant.n) < 0.5, rng.uniform(-0.01, 0.01, plant.n), dq)
        x = np.zeros(2 * plant.nq)
        x[plant.li] = q
        x[plant.ri] = gam * (q + torsion)
        x[plant.nq + np.array(plant.li)] = dq
        x[plant.nq + np.array(plant.ri)] = gam * w
        yield x, list(rng.uniform(-0.6, 0.6, plant.n))


@pytest.mark.parametrize(
    "name,variant",
    [
        ("a", "shipped"),
        ("b", "shipped"),
        ("c3", "shipped"),
        ("a", "no_position_term"),
        ("b", "true_sign"),
        ("a", "true_sign_no_position_term"),
        ("b", "no_ripple"),
        ("b", "tilted"),
        ("c3", "tilted"),
        ("a", "unconstrained"),
        ("c3", "unconstrained"),
        ("c3", "spatial"),
    ],
)
def test_the_kernels_forces_and_accelerations_equal_the_oracles(name, variant, monkeypatch):
    """
    Forces, drive torques and warm starts bit for bit; accelerations and lambda to round-off.

    The oracle's accelerations are Pinocchio's (frame functions and ``forwardDynamics``, or
    ABA without the constraint): the check of the compiled constrained dynamics against
    another implementation, for walls along an axis and tilted ones.
    """
    constrained = variant != "unconstrained"
    cfg = load_arm_config(name)
    if variant == "tilted":
        cfg = _tilted(cfg, 0.4)
    elif variant == "spatial":
        cfg = _spatial(_tilted(cfg, 0.4))
    elif constrained:
        cfg = _variant(cfg, variant)
    py, cc = OraclePlant(cfg, constrained), Plant(cfg, constrained)  # both compiled by now
    calls = []
    law = hd_module.torsion_law  # the oracle's drives call it once a root on the fast path
    monkeypatch.setattr(hd_module, "torsion_law", lambda *a: calls.append(1) or law(*a))
    rng = np.random.default_rng(5)
    iterated = 0
    for x, u in _states(py, rng, 60):
        q, v = x[:py.nq], x[py.nq:]
        before = len(calls)
        g_py, tau_py = py._forces(q, v, u)
        iterated += len(calls) - before > py.n  # the safeguarded iteration ran for a drive
        g_cc, tau_cc = cc._forces(q, v, u)
        assert g_py.tolist() == g_cc.tolist()
        assert tau_py == tau_cc
        warm = [[d.tau, d.dtheta, d.d1, d.d2] for d in py.drives]
        assert cc._drv.tolist() == warm
        a_py, lam_py, t_py = py.accelerations(0.3, x, u)
        a_cc, lam_cc, t_cc = cc.accelerations(0.3, x, u)
        assert t_py == t_cc
        scale = 1.0 + np.max(np.abs(a_py))
        assert np.max(np.abs(a_py - a_cc)) <= 1e-12 * scale
        assert abs(lam_py - lam_cc) <= 1e-12 * (1.0 + abs(lam_py))
        assert (lam_py == 0.0) == (not constrained)
        if constrained:
            r_py, r_cc = py._evaluate(0.3, q, v, u), cc._evaluate(0.3, q, v, u)
            assert np.max(np.abs(np.subtract(r_py[3], r_cc[3]))) <= 1e-14  # p_ee (m)
            assert abs(r_py[4] - r_cc[4]) <= 1e-14 and abs(r_py[5] - r_cc[5]) <= 1e-12
    assert iterated > 10  # far-off warm starts: the safeguarded iteration was compared too


@pytest.mark.parametrize("constrained", [True, False])
def test_the_plants_steps_equal_the_oracles(constrained):
    """Plant.step over 300 control periods, open loop: states and reports to 1e-9."""
    cfg = load_arm_config("b")
    plants = [OraclePlant(cfg, constrained), Plant(cfg, constrained)]
    q0 = np.array(cfg.task.ik_guess)
    for p in plants:
        p.consistent_initial_state(q0, np.zeros(cfg.n))
    h = cfg.simulation.control_period
    for k in range(300):
        u = [0.3 * np.sin(0.01 * k + i) for i in range(cfg.n)]
        s_py, s_cc = (p.step(u, k * h, (k + 1) * h) for p in plants)
        close = _close(1e-9)
        assert close(plants[0].x, plants[1].x)
        assert close(s_py.tau_fc, s_cc.tau_fc)
        assert close(s_py.constraint_force, s_cc.constraint_force)
        if constrained:
            assert abs(s_py.phi - s_cc.phi) < 1e-12 and abs(s_py.dphi - s_cc.dphi) < 1e-10
        assert close(s_py.ee, s_cc.ee)
    assert plants[0].plant_steps == plants[1].plant_steps == 300 * cfg.simulation.substeps


def _close(tol):
    """Return ``close(a, b)``: max |a - b| / (1 + |a|) <= tol, elementwise."""
    def close(a, b):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        return a.shape == b.shape and bool(np.all(np.abs(a - b) <= tol * (1.0 + np.abs(a))))
    return close


def _spatial(cfg):
    """Return cfg with skewed joint axes and an end effector off the flange's x axis."""
    mods = list(cfg.modules)
    for i, rpy in ((1, (0.4, -0.3, 0.2)), (2, (-0.5, 0.2, 0.6))):
        mods[i] = dataclasses.replace(mods[i], mount_rpy=rpy)
    return dataclasses.replace(cfg, modules=tuple(mods), ee_xyz=(0.02, -0.05, 0.04))


def _tilted(cfg, angle):
    """Return cfg with the wall's normal and the path turned by ``angle`` (rad) about y."""
    c, s = math.cos(angle), math.sin(angle)
    return dataclasses.replace(
        cfg,
        constraint=dataclasses.replace(cfg.constraint, normal=(c, 0.0, s)),
        task=dataclasses.replace(cfg.task, direction=(-s, 0.0, c)),
    )


@pytest.mark.parametrize(
    "name,controller,tilt", [("a", "insmc", 0.0), ("b", "smc", 0.0), ("c3", "insmc", 0.0),
                             ("a", "smc", 0.1)]
)
def test_the_closed_loop_equals_the_oracles(name, controller, tilt, monkeypatch):
    """
    simulate() with the kernel's plant and with the oracle: every time series to 1e-7 in 0.4 s.

    (The controllers' switching amplifies round-off: after 2 s the two differ by up to
    1e-6 rad in q.) The shipped walls are normal to a coordinate axis; a tilted wall takes the
    projection of the normal.
    """
    cfg = load_arm_config(name) if not tilt else _tilted(load_arm_config(name), tilt)
    out = {}
    for plant_class in (OraclePlant, Plant):
        monkeypatch.setattr(simulation, "Plant", plant_class)
        clear_shared_tracks()
        arrays, events, counters = simulate(cfg, controller, 0.4)
        assert counters["aborted"] is None
        out[plant_class] = arrays
    close = _close(1e-7)
    for key, val in out[OraclePlant].items():
        assert close(val, out[Plant][key]), key


def test_an_overload_is_the_oracles_event():
    """A torsion beyond eq. (2)'s range aborts the kernel's plant and the oracle alike."""
    cfg = load_arm_config("a")
    events = []
    for plant_class in (OraclePlant, Plant):
        plant = plant_class(cfg)
        plant.consistent_initial_state(np.array(cfg.task.ik_guess), np.zeros(cfg.n))
        x = plant.x.copy()
        x[plant.ri[1]] += plant.gamma[1] * 2.0 * TrueDrive(plant.hd[1]).limit
        plant.x = x
        with pytest.raises(SimulationAborted) as exc:
            plant.step([0.0] * cfg.n, 0.0, cfg.simulation.control_period)
        events.append(exc.value.event.as_dict())
    assert events[0] == events[1]
    assert events[0]["kind"] == "hd_overload" and events[0]["module"] == cfg.modules[1].name


def test_a_plant_refuses_to_be_copied():
    """The compiled path reads its own data by address: a copy would read the original's."""
    import copy
    import pickle

    plant = Plant(load_arm_config("a"))
    for copier in (copy.deepcopy, copy.copy, pickle.dumps):
        with pytest.raises(TypeError, match="cannot be copied"):
            copier(plant)


def test_the_compiled_wall_is_the_configs():
    """The kernel's wall (config.ramped_sine compiled) equals PlaneConstraint.wall, ramp too."""
    for name in ("a", "b", "c3"):
        c = load_arm_config(name).constraint
        assert c.ramp > 0.0 and c.amplitude != 0.0
        for t in np.linspace(0.0, 3.0 * c.ramp, 301):
            got = kn._wall(float(t), c.offset, c.amplitude, c.omega, c.phase, c.ramp)
            assert got == c.wall(float(t))


def test_the_kernel_refuses_a_model_whose_q_and_v_index_differently():
    """A joint with nq != nv (here a free flyer) would misplace the kernel's v indexes."""
    import pinocchio as pin

    plant = Plant(load_arm_config("a"))
    assert plant.model.nq == plant.model.nv  # the shipped arms: revolute joints only
    plant.model = pin.buildSampleModelHumanoidRandom()
    assert plant.model.nq != plant.model.nv
    with pytest.raises(RuntimeError, match="nq == nv"):
        plant._geometry()


def test_the_entries_are_the_dispatchers_machine_code():
    """
    A plant steps with plant_kernel.entry's entries: the same bits as through numba's dispatch.

    And an entry is only taken for the very argument types it was compiled for: other types
    get the dispatching function back (which would compile or refuse them).
    """
    cfg = load_arm_config("c3")
    plants = [Plant(cfg) for _ in range(2)]
    dispatched = plants[1]
    assert dispatched._period is not kn.period_at and dispatched._terms_at is not kn.terms_at
    dispatched._period, dispatched._terms_at = kn.period_at, kn.terms_at
    for p in plants:
        p.consistent_initial_state(np.array(cfg.task.ik_guess), np.zeros(cfg.n))
    h = cfg.simulation.control_period
    for k in range(50):
        u = [0.3 * math.sin(0.01 * k + i) for i in range(cfg.n)]
        s = [p.step(u, k * h, (k + 1) * h) for p in plants]
        assert s[0].constraint_force == s[1].constraint_force
    assert np.array_equal(plants[0].x, plants[1].x)
    assert not np.array_equal(plants[0].x, Plant(cfg).x)  # it moved
    p = plants[0]
    args = (p._w.astype(np.float32), 0, 0.0, p._zeros, p.nq, p._idx, p._par, p._drv)
    assert kn.entry(kn.stage, args) is kn.stage
    args = (p._w, 0, 0.0, p._zeros, p.nq, p._idx, p._par, p._drv)
    assert kn.entry(kn.stage, args) is not kn.stage


def _integrate_with_array_arguments(p, tau, t0, t1):
    """Plant._integrate stage by stage: the kernel's functions called with the arrays."""
    n, nq, w = p.substeps, p.nq, p._w
    h = (t1 - t0) / n
    hh, h6 = 0.5 * h, h / 6.0
    w[kn.X] = p.x
    w[kn.TAU, :p.n] = tau

    def terms():
        kn.rigid_body_terms(w[kn.XS], nq, p._body, p._rb, *p._terms)

    for j in range(n):
        t = t0 + j * h
        assert kn.stage(w, 0, 0.0, p._zeros, nq, p._idx, p._par, p._drv)[0] == 0
        for s, c, ts in ((1, hh, t), (2, hh, t + hh), (3, h, t + hh)):
            terms()
            code = kn.next_stage(w, s, c, p._idx, p._par, p._drv, p._geo, p._ptr, ts, p._lf)
            assert code[0] == 0
        terms()
        kn.last_stage(w, h6, p._geo, p._ptr, t + h, p._lf)
    p.x = w[kn.X].copy()
    p.t = t1


_ARMS = {
    "a": lambda: load_arm_config("a"),
    "b": lambda: load_arm_config("b"),
    "c6": lambda: load_arm_config("c6"),
    "c3 spatial": lambda: _spatial(load_arm_config("c3")),
    "c3 tilted": lambda: _tilted(load_arm_config("c3"), 0.3),
}


@pytest.mark.parametrize("name", sorted(_ARMS))
def test_the_rigid_body_terms_equal_pinocchios(name):
    """
    plant_kernel.rigid_body_terms against Pinocchio's computeAllTerms, at random states.

    M and the nonlinear effects C(q, v) v + g (Pinocchio's CRBA and RNEA), the joints' world
    Jacobian, the end effector's parent joint's placement, and its spatial velocity and
    velocity-product acceleration in its own frame: what the constrained solve reads.
    """
    import pinocchio as pin

    p = Plant(_ARMS[name]())
    data = p.model.createData()
    par = p.model.frames[p.arm.ee_frame].parentJoint
    rng = np.random.default_rng(3)
    for _ in range(25):
        q, v = rng.uniform(-2.5, 2.5, p.nq), rng.uniform(-4.0, 4.0, p.nq)
        m, nle, jac = p._rigid_body_terms(q, v)
        pin.computeAllTerms(p.model, data, q, v)
        scale = np.abs(data.M).max()
        assert np.abs(m - data.M).max() <= 1e-13 * scale
        assert np.abs(nle - data.nle).max() <= 1e-13 * (1.0 + np.abs(data.nle).max())
        assert np.abs(jac - data.J).max() <= 1e-13
        rt, op, vl, al = p._terms[3:]
        assert np.abs(rt.T - data.oMi[par].rotation).max() <= 1e-14
        assert np.abs(op - data.oMi[par].translation).max() <= 1e-14
        assert np.abs(vl - data.v[par].vector).max() <= 1e-13 * (1.0 + np.abs(vl).max())
        assert np.abs(al - data.a[par].vector).max() <= 1e-13 * (1.0 + np.abs(al).max())


def test_the_compiled_plant_refuses_joints_it_does_not_model():
    """A prismatic joint, or a joint after its child: refused by name, not integrated wrongly."""
    import pinocchio as pin

    plant = Plant(load_arm_config("a"))
    model = pin.Model()
    j = model.addJoint(0, pin.JointModelPZ(), pin.SE3.Identity(), "slide")
    model.appendBodyToJoint(j, pin.Inertia.Random(), pin.SE3.Identity())
    model.addFrame(pin.Frame("end_effector", j, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    plant.model, plant.nq = model, 1
    plant.arm = dataclasses.replace(plant.arm, ee_frame=model.getFrameId("end_effector"))
    with pytest.raises(RuntimeError, match="revolute"):
        plant._bodies()


@pytest.mark.parametrize("name", ["a", "c6"])
def test_the_context_reaches_the_plants_own_arrays(name):
    """
    The stages called with the context (one argument) equal the stages called with the arrays.

    Bit for bit, state and drive states, over 200 periods of a closed-loop-like drive; a
    context pointing at another plant's arrays would move that plant instead.
    """
    cfg = load_arm_config(name)
    a, b = Plant(cfg), Plant(cfg)
    for p in (a, b):
        p.consistent_initial_state(np.array(cfg.task.ik_guess), np.zeros(cfg.n))
    h = cfg.simulation.control_period
    for k in range(200):
        u = [0.4 * math.sin(0.02 * k + i) for i in range(cfg.n)]
        a._integrate(a.saturate(u, k * h), k * h, (k + 1) * h)
        _integrate_with_array_arguments(b, b.saturate(u, k * h), k * h, (k + 1) * h)
        assert np.array_equal(a.x, b.x)
    assert np.array_equal(a._drv, b._drv)
    assert not np.array_equal(a.x, Plant(cfg).x)  # it moved


def test_a_context_refuses_arrays_of_another_layout():
    """Wrong dtype, shape or memory order: the addresses would be read wrongly, so refused."""
    p = Plant(load_arm_config("a"))
    good = (p._w, p._idx, p._par, p._drv, p._geo, p._lf, p._ptr, p._body, p._rb, p._rep)
    assert kn.context(*good).tolist()[:7] == p._ptr.tolist()
    for i, bad in ((0, np.asfortranarray(p._w)), (1, p._idx.astype(np.int32)),
                   (3, p._drv[:, :3]), (5, p._lf[:-1]), (7, p._body[:-1]), (9, p._rep[:-1])):
        args = list(good)
        args[i] = bad
        with pytest.raises(ValueError, match="C-contiguous"):
            kn.context(*args)
