"""
The simulator's output topics: what the arm does, for the recording, the metrics and RViz.

``/joint_states``, ``/constraint_force``, ``/end_effector/actual`` and ``/end_effector/desired``
at every step (the metrics read them from the recording), ``/arm_markers`` at ``marker_rate_hz``,
the plant's status on ``/diagnostics`` at ``diagnostics_rate_hz`` and every event as it happens.
None of these is read by a module: they leave the step's critical path (docs/interfaces.md).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PointStamped, WrenchStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from reconfig_insmc.core import interfaces, linalg
from reconfig_insmc.core.arm import build_arm_model
from reconfig_insmc.core.plant import PlantEvent
from reconfig_insmc.ros import cdr
from reconfig_insmc.ros import common as rc

ERROR_EVENTS = (
    "module_lost",
    "module_refused",
    "malformed_command",
    "hd_overload",
    "torque_limit",
    "non_finite_state",
    "non_finite_acceleration",
    "reconfiguration_failed",
)
_EVERY_STEP = (
    interfaces.JOINT_STATES,
    interfaces.CONSTRAINT_FORCE,
    interfaces.EE_ACTUAL,
    interfaces.EE_DESIRED,
)


class Outputs:
    """
    Publish the arm's output topics for one node; ``count(topic)`` counts each message sent.

    :meth:`prepare` sets up an episode's arm (joint names, constraint, the visual model).
    """

    def __init__(self, node, count, marker_rate_hz: float, diagnostics_rate_hz: float):
        self.node, self.count = node, count
        self.marker_rate_hz, self.diagnostics_rate_hz = marker_rate_hz, diagnostics_rate_hz
        pub = node.create_publisher
        self.pub_js = pub(JointState, interfaces.JOINT_STATES, rc.STEP_QOS)
        self.pub_force = pub(WrenchStamped, interfaces.CONSTRAINT_FORCE, rc.STEP_QOS)
        self.pub_ee = pub(PointStamped, interfaces.EE_ACTUAL, rc.STEP_QOS)
        self.pub_ee_ref = pub(PointStamped, interfaces.EE_DESIRED, rc.STEP_QOS)
        self.pub_diag = pub(DiagnosticArray, interfaces.DIAGNOSTICS, rc.STEP_QOS)
        self.pub_markers = pub(MarkerArray, interfaces.MARKERS, rc.STEP_QOS)
        self._stamp = JointState().header.stamp

    def publishers(self) -> dict:
        """Return topic -> publisher of every output topic but ``/diagnostics``."""
        return {
            interfaces.JOINT_STATES: self.pub_js,
            interfaces.CONSTRAINT_FORCE: self.pub_force,
            interfaces.EE_ACTUAL: self.pub_ee,
            interfaces.EE_DESIRED: self.pub_ee_ref,
            interfaces.MARKERS: self.pub_markers,
        }

    def prepare(self, cfg, names: list[str]) -> None:
        """Set up the messages and the visual model of the arm ``cfg`` (modules ``names``)."""
        self.cfg = cfg
        self._normal = np.asarray(cfg.constraint.normal, dtype=float)
        n = len(names)
        self._js = cdr.joint_state_layout(
            list(names) + [m + "_motor" for m in names], 2 * n, 2 * n, 2 * n
        )
        self._wrench = cdr.wrench_stamped_layout(interfaces.WORLD_FRAME)
        self._point = cdr.point_stamped_layout(interfaces.WORLD_FRAME)
        h = cfg.simulation.control_period
        self._marker_every = max(1, int(round(1.0 / (self.marker_rate_hz * h))))
        self._diag_every = max(1, int(round(1.0 / (self.diagnostics_rate_hz * h))))
        arm = build_arm_model(cfg, with_rotors=False)
        self._vis_model, self._vis_data = arm.model, arm.model.createData()
        self._vis_joints, self._vis_ee = arm.link_joint_ids, arm.ee_frame
        npts = len(self._vis_joints) + 1
        # the markers as bytes: building and converting the Python message took about 0.4 ms
        self._markers = cdr.PatchLayout(
            self._marker_array, 5, 3 * npts + 3 * (npts - 1) + 13, serialize_message
        )

    def publish(self, k: int, k_ns: int, row: dict, status, later=None) -> None:
        """
        Publish step k's outputs (stamped ``k_ns``) from the plant's ``row``.

        ``status()`` gives the values of the plant's diagnostics when they are due. ``later``:
        a function that takes the markers' and diagnostics' publishing (built as Python
        messages, up to a millisecond) to run when the step loop has time; None: at once.
        """
        values = [*row["q"], *row["theta_m"], *row["dq"], *row["dtheta_m"]]
        values += [*row["tau_fc"], *row["u"]]
        self.pub_js.publish(self._js.pack(k_ns, *map(float, values)))
        f = row["lambda"] * self._normal
        self.pub_force.publish(self._wrench.pack(k_ns, *map(float, f), 0.0, 0.0, 0.0))
        self.pub_ee.publish(self._point.pack(k_ns, *map(float, row["ee"])))
        self.pub_ee_ref.publish(self._point.pack(k_ns, *map(float, row["ee_ref"])))
        for t in _EVERY_STEP:
            self.count(t)
        if k % self._marker_every == 0 or k % self._diag_every == 0:
            if later is None:
                self._publish_slow(k, k_ns, row, status())
            else:
                later(lambda values=status(): self._publish_slow(k, k_ns, row, values))

    def _publish_slow(self, k: int, k_ns: int, row: dict, status: tuple) -> None:
        """Publish step k's markers and plant diagnostics, those that are due."""
        stamp = self._stamp
        interfaces.ns_to_stamp(k_ns, stamp)
        if k % self._marker_every == 0:
            self.pub_markers.publish(self._markers.pack(k_ns, self.marker_values(row)))
            self.count(interfaces.MARKERS)
        if k % self._diag_every == 0:
            self.publish_status(stamp, *status)

    def publish_status(self, stamp, level: int, message: str, values: dict) -> None:
        """Publish the plant's status on ``/diagnostics`` (``plant_simulator/plant``)."""
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        s = DiagnosticStatus(
            level=level, name=interfaces.PLANT_STATUS, hardware_id=self.cfg.name, message=message
        )
        s.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr.status = [s]
        self.pub_diag.publish(arr)
        self.count(interfaces.DIAGNOSTICS)  # a lower bound: the modules publish there too

    def publish_event(self, ev: PlantEvent, period_ns: int, h: float) -> None:
        """Publish one event on ``/diagnostics``, stamped with the step it happened at."""
        arr = DiagnosticArray()
        interfaces.ns_to_stamp(int(round(ev.t / h)) * period_ns, arr.header.stamp)
        level = DiagnosticStatus.ERROR if ev.kind in ERROR_EVENTS else DiagnosticStatus.WARN
        arr.status = [
            DiagnosticStatus(
                level=level,
                name=interfaces.PLANT_EVENT_PREFIX + ev.kind,
                hardware_id=ev.module,
                message=ev.detail,
            )
        ]
        self.pub_diag.publish(arr)
        self.count(interfaces.DIAGNOSTICS)

    def marker_values(self, row: dict) -> list[float]:
        """
        Return the markers' coordinates of a step (m): links, joints, end effector, target, wall.

        The points through the joints to the end effector (forward kinematics of ``row['q']``),
        the same points without the last, the end effector, its target, the wall's centre and
        its orientation (a quaternion x, y, z, w): the values of :meth:`markers`.
        """
        model, data = self._vis_model, self._vis_data
        pin.framesForwardKinematics(model, data, np.asarray(row["q"], dtype=float))
        pts = [data.oMi[j].translation for j in self._vis_joints]
        pts.append(data.oMf[self._vis_ee].translation)
        n = self._normal
        ref = np.asarray(row["ee_ref"], dtype=float)
        d = self.cfg.constraint.wall(row["t"])[0]
        out = [float(c) for p in pts for c in p]
        out += out[: 3 * (len(pts) - 1)]
        out += [float(c) for c in pts[-1]] + [float(c) for c in ref]
        out += [float(c) for c in n * d + ref - n * linalg.dot(n.tolist(), ref.tolist())]
        out += list(_quat_x_to(n))
        return out

    def markers(self, stamp, row: dict) -> MarkerArray:
        """Draw the links through the joints, the joints, the end effector and the wall."""
        return self._marker_array([(stamp.sec, stamp.nanosec)] * 5, self.marker_values(row))

    def _marker_array(self, stamps, v) -> MarkerArray:
        """Return the MarkerArray of :meth:`marker_values` ``v`` with ``stamps`` (sec, nanosec)."""
        npts = len(self._vis_joints) + 1
        stamp = [Time(sec=sec, nanosec=nsec) for sec, nsec in stamps]
        pts = [Point(x=v[i], y=v[i + 1], z=v[i + 2]) for i in range(0, 3 * npts, 3)]
        j = 3 * npts
        joints_pts = [
            Point(x=v[i], y=v[i + 1], z=v[i + 2]) for i in range(j, j + 3 * (npts - 1), 3)
        ]
        j += 3 * (npts - 1)
        links = _marker(stamp[0], 0, Marker.LINE_STRIP, (0.04, 0.0, 0.0), (0.2, 0.4, 0.8, 1.0))
        links.points = pts
        joints = _marker(stamp[1], 1, Marker.SPHERE_LIST, (0.07,) * 3, (0.9, 0.6, 0.1, 1.0))
        joints.points = joints_pts
        ee = _marker(stamp[2], 2, Marker.SPHERE, (0.05,) * 3, (0.8, 0.1, 0.1, 1.0))
        ee.pose.position = Point(x=v[j], y=v[j + 1], z=v[j + 2])
        target = _marker(stamp[3], 3, Marker.SPHERE, (0.03,) * 3, (0.1, 0.8, 0.1, 0.8))
        target.pose.position = Point(x=v[j + 3], y=v[j + 4], z=v[j + 5])
        wall = _marker(stamp[4], 4, Marker.CUBE, (0.005, 0.8, 0.8), (0.6, 0.6, 0.6, 0.4))
        wall.pose.position = Point(x=v[j + 6], y=v[j + 7], z=v[j + 8])
        o = wall.pose.orientation
        o.x, o.y, o.z, o.w = v[j + 9: j + 13]
        out = MarkerArray()
        out.markers = [links, joints, ee, target, wall]
        return out


def _marker(stamp, mid: int, mtype: int, scale, color) -> Marker:
    m = Marker()
    m.header.frame_id = interfaces.WORLD_FRAME
    m.header.stamp = stamp
    m.ns = "arm"
    m.id = mid
    m.type = mtype
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = scale
    m.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
    m.lifetime = Duration(sec=0, nanosec=0)
    return m


def _quat_x_to(n: np.ndarray) -> tuple[float, float, float, float]:
    """Return the quaternion (x, y, z, w) that rotates the x axis onto the unit vector n."""
    n0, n1, n2 = (float(v) for v in n)
    c = n0  # x . n
    if c < -1 + 1e-12:
        return (0.0, 0.0, 1.0, 0.0)
    q = [0.0, -n2, n1, 1.0 + c]  # (x cross n, 1 + x . n), normalized
    s = linalg.norm(q)
    return tuple(v / s for v in q)  # type: ignore[return-value]
