"""
The precompiled CDR layouts against rclpy's own serialization.

The layouts' bytes must decode, with ``rclpy.serialization.deserialize_message``, to the messages
they stand for, and :func:`decode_joint_state` must read what ``serialize_message`` writes.
Values are compared, not bytes: the padding differs between serializers.
"""

from __future__ import annotations

import random

import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import PointStamped, WrenchStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from reconfig_insmc.ros import cdr  # noqa: E402

STAMPS = [0, 1, 999_999_999, 1_000_000_000, 12_345_678_901, 2**31 * 1_000_000_000 - 1]


def _values(rng, n):
    special = [0.0, -0.0, 1e-300, -1e300, float("inf"), 3.141592653589793]
    return [
        rng.choice(special) if rng.random() < 0.2 else rng.uniform(-1e3, 1e3) for _ in range(n)
    ]


def _names(rng, n):
    return ["".join(rng.choice("abcj_12") for _ in range(rng.randint(0, 13))) for _ in range(n)]


@pytest.mark.parametrize("seed", range(40))
def test_joint_state_layout_decodes_to_the_message(seed):
    rng = random.Random(seed)
    names = _names(rng, rng.randint(0, 6))
    shape = [rng.randint(0, 6) for _ in range(3)]
    frame = rng.choice(["", "world", "a_frame_id_of_odd_length"])
    layout = cdr.joint_state_layout(names, *shape, frame_id=frame)
    stamp = rng.choice(STAMPS)
    vals = [_values(rng, n) for n in shape]
    msg = deserialize_message(layout.pack(stamp, *sum(vals, [])), JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(stamp, 1_000_000_000)
    assert msg.header.frame_id == frame and list(msg.name) == names
    assert [list(msg.position), list(msg.velocity), list(msg.effort)] == vals


@pytest.mark.parametrize("seed", range(40))
def test_decode_joint_state_reads_what_rclpy_serializes(seed):
    rng = random.Random(1000 + seed)
    m = JointState()
    stamp = rng.choice(STAMPS)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    m.header.frame_id = rng.choice(["", "w", "world_frame"])
    m.name = _names(rng, rng.randint(0, 5))
    m.position = _values(rng, rng.randint(0, 5))
    m.velocity = _values(rng, rng.randint(0, 5))
    m.effort = _values(rng, rng.randint(0, 5))
    got = cdr.decode_joint_state(serialize_message(m))
    assert got == (stamp, list(m.position), list(m.velocity), list(m.effort))


@pytest.mark.parametrize("seed", range(40))
def test_decode_joint_trajectory_reads_what_rclpy_serializes(seed):
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    rng = random.Random(2000 + seed)
    m = JointTrajectory()
    stamp = rng.choice(STAMPS)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    m.header.frame_id = rng.choice(["", "w", "world_frame"])
    m.joint_names = _names(rng, rng.randint(0, 4))
    expect = []
    for _ in range(rng.randint(0, 7)):
        vals = [_values(rng, rng.randint(0, 3)) for _ in range(4)]
        tfs = rng.randint(0, 10**11)
        sec, nsec = divmod(tfs, 1_000_000_000)
        m.points.append(
            JointTrajectoryPoint(
                positions=vals[0], velocities=vals[1], accelerations=vals[2], effort=vals[3],
                time_from_start=Duration(sec=sec, nanosec=nsec),
            )
        )
        expect.append((*vals, tfs))
    assert cdr.decode_joint_trajectory(serialize_message(m)) == (
        stamp, list(m.joint_names), expect
    )


@pytest.mark.parametrize("seed", range(12))
def test_a_chunk_of_one_joint_points_reads_what_rclpy_serializes(seed, monkeypatch):
    """
    Read a reference chunk's layout at once, and fall back to point by point when it differs.

    Point counts 1-101 and names of every length mod 8 (the points' offsets); one point with
    another count, anywhere, must give that point as it is.
    """
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    rng = random.Random(3000 + seed)
    for odd in (None, "positions", "effort", "velocities"):
        m = JointTrajectory()
        m.header.stamp.sec = rng.randint(0, 100)
        m.header.frame_id = "f" * rng.randint(0, 7)
        m.joint_names = ["j" * rng.randint(1, 8)]
        n = rng.choice([1, 2, 3, 100, 101, rng.randint(4, 99)])
        expect = []
        for j in range(n):
            vals = [[rng.uniform(-1, 1)], [rng.uniform(-1, 1)], [rng.uniform(-1, 1)], []]
            if odd is not None and j == n // 2:
                key = ("positions", "velocities", "accelerations", "effort").index(odd)
                vals[key] = vals[key] + [0.5]
            tfs = j * 1_000_000 + rng.randint(0, 999_999)
            m.points.append(
                JointTrajectoryPoint(
                    positions=vals[0], velocities=vals[1], accelerations=vals[2], effort=vals[3],
                    time_from_start=Duration(sec=tfs // 10**9, nanosec=tfs % 10**9),
                )
            )
            expect.append((*vals, tfs))
        with monkeypatch.context() as mp:
            if odd is None:  # the chunk's own layout is read at once, never point by point
                mp.setattr(cdr, "_doubles", None)
            got = cdr.decode_joint_trajectory(serialize_message(m))
        assert got == (m.header.stamp.sec * 10**9, list(m.joint_names), expect), (odd, n)


def test_joint_trajectory_layout_round_trips_through_the_decoder():
    layout = cdr.joint_trajectory_layout(["joint1"], 3)
    vals = [0.1, 0.2, 0.3, 5, 7, -1.0, -2.0, -3.0, 6, 8, 1e-9, 2e-9, 3e-9, 0, 999_999_999]
    stamp, names, points = cdr.decode_joint_trajectory(layout.pack(12_000_000_345, *vals))
    assert (stamp, names) == (12_000_000_345, ["joint1"])
    assert points == [
        ([0.1], [0.2], [0.3], [], 5_000_000_007),
        ([-1.0], [-2.0], [-3.0], [], 6_000_000_008),
        ([1e-9], [2e-9], [3e-9], [], 999_999_999),
    ]


@pytest.mark.parametrize("cut", [0, 3, 9, 20, 40, 77])
def test_decode_joint_trajectory_refuses_cut_bytes(cut):
    data = cdr.joint_trajectory_layout(["joint1"], 2).pack(1, *[0.5] * 3, 0, 1, *[0.5] * 3, 0, 2)
    assert len(data) > cut
    with pytest.raises(cdr.CdrError):
        cdr.decode_joint_trajectory(data[:cut])


def test_wrench_and_point_layouts_decode_to_the_messages():
    w = deserialize_message(
        cdr.wrench_stamped_layout("world").pack(7_000_000_003, 1.5, -2.0, 3.0, 0.25, 0.0, -9.0),
        WrenchStamped,
    )
    assert (w.header.stamp.sec, w.header.stamp.nanosec, w.header.frame_id) == (7, 3, "world")
    f, t = w.wrench.force, w.wrench.torque
    assert (f.x, f.y, f.z, t.x, t.y, t.z) == (1.5, -2.0, 3.0, 0.25, 0.0, -9.0)
    p = deserialize_message(cdr.point_stamped_layout("w").pack(42, 0.1, 0.2, 0.3), PointStamped)
    assert (p.header.stamp.nanosec, p.header.frame_id) == (42, "w")
    assert (p.point.x, p.point.y, p.point.z) == (0.1, 0.2, 0.3)


@pytest.mark.parametrize("cut", [0, 3, 9, 20, 51])
def test_decode_joint_state_refuses_cut_bytes(cut):
    m = JointState(name=["joint1", "joint1_motor"], position=[1.0, 2.0], velocity=[3.0, 4.0])
    with pytest.raises(cdr.CdrError):
        cdr.decode_joint_state(serialize_message(m)[:cut])


def _outputs(config):
    import rclpy

    from reconfig_insmc.core.config import load_arm_config
    from reconfig_insmc.ros.sim_outputs import Outputs

    class _Node:  # what Outputs needs of a node: publishers
        def create_publisher(self, *a, **kw):
            return None

    cfg = load_arm_config(config)
    out = Outputs(_Node(), lambda *a, **kw: None, 25.0, 10.0)
    out.prepare(cfg, [m.name for m in cfg.modules])
    assert rclpy is not None
    return cfg, out


@pytest.mark.parametrize("config", ["a", "b"])
def test_marker_bytes_decode_to_the_markers_and_end_at_the_plants_end_effector(config):
    """
    The markers' bytes decode to the MarkerArray that rclpy serializes from the Python message.

    The bytes are a template with its stamps and coordinates written in place. The link strip
    ends at the plant's end effector (the plant's own kinematics, with its rotors), the target
    at the reference's.
    """
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import MarkerArray

    from reconfig_insmc.core.simulation import SimulationCore

    cfg, out = _outputs(config)
    core = SimulationCore(cfg)
    rng = random.Random(3)
    for k in range(0, 400, 57):
        _, meas, _ = core.observe(k)
        row = core.apply(k, [rng.uniform(-0.05, 0.05) for _ in meas], meas)
        k_ns = STAMPS[k % len(STAMPS)]
        got = deserialize_message(out._markers.pack(k_ns, out.marker_values(row)), MarkerArray)
        stamp = Time(sec=k_ns // 10**9, nanosec=k_ns % 10**9)
        # as rclpy serializes the Python message (its colours are float32 in the bytes)
        assert got == deserialize_message(serialize_message(out.markers(stamp, row)), MarkerArray)
        links, joints, ee, target, wall = got.markers
        assert all(m.header.stamp == stamp for m in got.markers)
        end = links.points[-1]
        assert max(abs(a - b) for a, b in zip((end.x, end.y, end.z), row["ee"])) < 1e-12
        assert (ee.pose.position.x, ee.pose.position.y) == (end.x, end.y)
        assert joints.points == links.points[:-1] and len(joints.points) == cfg.n
        p = target.pose.position
        assert (p.x, p.y, p.z) == tuple(float(c) for c in row["ee_ref"])


def test_a_patch_layout_refuses_a_template_that_does_not_hold_each_value_once():
    """A build that drops or repeats a value cannot be patched: one clear error."""
    from geometry_msgs.msg import Point

    ok = cdr.PatchLayout(lambda st, v: Point(x=v[0], y=v[1], z=v[2]), 0, 3, serialize_message)
    got = deserialize_message(ok.pack(0, [1.5, -2.0, 3.25]), Point)
    assert got == Point(x=1.5, y=-2.0, z=3.25)
    for build in (lambda st, v: Point(x=v[0], y=v[0], z=v[2]), lambda st, v: Point(x=v[0])):
        with pytest.raises(cdr.CdrError):
            cdr.PatchLayout(build, 0, 3, serialize_message)
