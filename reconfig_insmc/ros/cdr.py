"""
Precompiled CDR layouts of the fixed-size messages of a step, for rclpy's serialized path.

A step's messages have the same shape at every step (the same joint names, the same number of
values), so their CDR bytes differ only in the stamp and the values. A layout is one
``struct.Struct`` that writes the constant parts as they are and the stamp and values into
their slots: ``Publisher.publish(layout.pack(...))`` then sends a message that no Python
message object was built for. :func:`decode_joint_state` reads any JointState from its bytes
(``create_subscription(..., raw=True)``), whoever serialized it.

The encoding is plain CDR, little endian (encapsulation ``00 01 00 00``), as rmw_fastrtps_cpp
writes it: sizes and counts are uint32 aligned to 4, doubles are aligned to 8, alignment counts
from the end of the 4-byte encapsulation header.
"""

from __future__ import annotations

import struct

_ENCAPSULATION_LE = b"\x00\x01\x00\x00"


class _Builder:
    """Collect a message's CDR segments: constant bytes, and value slots of struct codes."""

    def __init__(self):
        self.fmt = ["<"]
        self.consts: list = []  # per slot of the format: a constant (bytes) or None (a value)
        self.pos = 0  # offset in the payload (after the encapsulation header)

    def _const(self, b: bytes) -> None:
        if b:
            self.fmt.append(f"{len(b)}s")
            self.consts.append(b)
            self.pos += len(b)

    def _align(self, n: int) -> None:
        self._const(b"\x00" * (-self.pos % n))

    def value(self, code: str, size: int) -> None:
        self._align(size)
        self.fmt.append(code)
        self.consts.append(None)
        self.pos += size

    def uint32(self, v: int) -> None:
        self._align(4)
        self._const(struct.pack("<I", v))

    def string(self, s: str) -> None:
        b = s.encode() + b"\x00"
        self.uint32(len(b))
        self._const(b)

    def doubles(self, n: int, counted: bool = True) -> None:
        if counted:
            self.uint32(n)
        for _ in range(n):
            self.value("d", 8)

    def stamp(self) -> None:
        self.value("i", 4)
        self.value("I", 4)

    def header(self, frame_id: str) -> None:
        self.stamp()
        self.string(frame_id)


class Layout:
    """One message shape: ``pack(stamp_ns, *values)`` gives its serialized bytes."""

    def __init__(self, builder: _Builder):
        self._struct = struct.Struct("".join(builder.fmt))
        self._consts = builder.consts
        # positions of the value slots in the argument list of struct.pack
        self._slots = [i for i, c in enumerate(builder.consts) if c is None]
        self.size = 4 + self._struct.size

    def pack(self, stamp_ns: int, *values: float) -> bytes:
        """Return the message's bytes: stamp ``stamp_ns`` (sim time, ns) and ``values``."""
        args = list(self._consts)
        slots = self._slots
        args[slots[0]] = stamp_ns // 1_000_000_000
        args[slots[1]] = stamp_ns % 1_000_000_000
        for i, v in zip(slots[2:], values):
            args[i] = v
        return _ENCAPSULATION_LE + self._struct.pack(*args)


class PatchLayout:
    """
    A message of fixed shape as bytes with its stamps and doubles written in place.

    For a shape too irregular for a :class:`Layout` (a MarkerArray: strings, nested sequences).
    ``build(stamps, values)`` returns the message with the ``(sec, nanosec)`` of ``stamps`` in
    its ``n_stamps`` stamp fields and ``values`` in its ``n_values`` float64 fields. It is
    serialized once with distinct sentinels (``serialize``, rclpy's own): each one must occur
    exactly once in the bytes, and its offset is where :meth:`pack` writes. Raises CdrError if
    a sentinel is missing or repeated (a field ``build`` does not copy as given).
    """

    def __init__(self, build, n_stamps: int, n_values: int, serialize):
        stamps = [(_SEC_SENTINEL + i, _NSEC_SENTINEL - i) for i in range(n_stamps)]
        values = [_VALUE_SENTINEL + i for i in range(n_values)]
        template = serialize(build(stamps, values))
        if template[:4] != _ENCAPSULATION_LE:
            raise CdrError(f"expected little-endian CDR, got header {template[:4].hex()}")
        self._template = bytes(template)
        self._stamps = [self._offset(_STAMP.pack(*st)) for st in stamps]
        self._values = [self._offset(_F64.pack(v)) for v in values]

    def _offset(self, pattern: bytes) -> int:
        t = self._template
        at = t.find(pattern)
        if at < 0 or t.find(pattern, at + 1) >= 0:
            raise CdrError(f"a field of the template is {'repeated' if at >= 0 else 'missing'}")
        return at

    def pack(self, stamp_ns: int, values) -> bytes:
        """Return the message's bytes: every stamp ``stamp_ns`` (sim time, ns), ``values``."""
        buf = bytearray(self._template)
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        for off in self._stamps:
            _STAMP.pack_into(buf, off, sec, nsec)
        for off, v in zip(self._values, values, strict=True):
            _F64.pack_into(buf, off, v)
        return bytes(buf)


_STAMP, _F64 = struct.Struct("<iI"), struct.Struct("<d")
#: template values no real field holds: 8 bytes each, distinct, exact as doubles and stamps
_VALUE_SENTINEL = 123456789.125
_SEC_SENTINEL, _NSEC_SENTINEL = 0x7FFE0000, 999_999_999


def joint_state_layout(
    names: list[str], positions: int, velocities: int, efforts: int, frame_id: str = ""
) -> Layout:
    """Layout of a ``sensor_msgs/JointState``: values are positions, velocities, efforts."""
    b = _Builder()
    b.header(frame_id)
    b.uint32(len(names))
    for n in names:
        b.string(n)
    b.doubles(positions)
    b.doubles(velocities)
    b.doubles(efforts)
    return Layout(b)


def joint_trajectory_layout(joint_names: list[str], points: int) -> Layout:
    """
    Layout of a ``trajectory_msgs/JointTrajectory`` of one joint and ``points`` points.

    Values, per point: position, velocity, acceleration, then ``time_from_start`` as seconds
    and nanoseconds (no effort).
    """
    b = _Builder()
    b.header("")
    b.uint32(len(joint_names))
    for n in joint_names:
        b.string(n)
    b.uint32(points)
    for _ in range(points):
        b.doubles(1)
        b.doubles(1)
        b.doubles(1)
        b.doubles(0)
        b.value("i", 4)
        b.value("I", 4)
    return Layout(b)


def clock_layout() -> Layout:
    """Layout of a ``rosgraph_msgs/Clock``: no values but the stamp."""
    b = _Builder()
    b.stamp()
    return Layout(b)


def wrench_stamped_layout(frame_id: str) -> Layout:
    """Layout of a ``geometry_msgs/WrenchStamped``: values force x y z, torque x y z."""
    b = _Builder()
    b.header(frame_id)
    b.doubles(6, counted=False)
    return Layout(b)


def point_stamped_layout(frame_id: str) -> Layout:
    """Layout of a ``geometry_msgs/PointStamped``: values x y z."""
    b = _Builder()
    b.header(frame_id)
    b.doubles(3, counted=False)
    return Layout(b)


class CdrError(ValueError):
    """Bytes that are not a CDR-encoded message of the expected type."""


def decode_joint_state(data: bytes) -> tuple[int, list[float], list[float], list[float]]:
    """
    Read a serialized ``sensor_msgs/JointState``: (stamp in ns, position, velocity, effort).

    Either byte order; the names are skipped. Raises CdrError for bytes too short or malformed.
    """
    try:
        if data[1] == 1:
            e, u32, i32 = "<", _U32_LE, _I32_LE
        else:
            e, u32, i32 = ">", _U32_BE, _I32_BE
        sec = i32.unpack_from(data, 4)[0]
        nsec = u32.unpack_from(data, 8)[0]
        pos = 8  # payload offset after the stamp
        n = u32.unpack_from(data, 4 + pos)[0]  # frame_id
        pos += 4 + n
        pos += -pos % 4
        count = u32.unpack_from(data, 4 + pos)[0]  # names
        pos += 4
        for _ in range(count):
            pos += -pos % 4
            pos += 4 + u32.unpack_from(data, 4 + pos)[0]
        seqs = []
        for _ in range(3):
            values, pos = _doubles(data, pos, e, u32)
            seqs.append(values)
    except (struct.error, IndexError) as exc:
        raise CdrError(f"not a serialized sensor_msgs/JointState: {exc}") from None
    return sec * 1_000_000_000 + nsec, seqs[0], seqs[1], seqs[2]


def decode_joint_trajectory(data: bytes) -> tuple[int, list[str], list[tuple]]:
    """
    Read a serialized ``trajectory_msgs/JointTrajectory``: (stamp in ns, joint names, points).

    Each point is ``(positions, velocities, accelerations, effort, time_from_start in ns)``,
    the first four as lists of floats. Either byte order; ``header.frame_id`` is skipped.
    Raises CdrError for bytes too short or malformed.
    """
    try:
        if data[1] == 1:
            e, u32, i32 = "<", _U32_LE, _I32_LE
        else:
            e, u32, i32 = ">", _U32_BE, _I32_BE
        stamp = i32.unpack_from(data, 4)[0] * 1_000_000_000 + u32.unpack_from(data, 8)[0]
        pos = 8 + 4 + u32.unpack_from(data, 12)[0]  # payload offset after frame_id
        pos += -pos % 4
        count = u32.unpack_from(data, 4 + pos)[0]
        pos += 4
        names = []
        for _ in range(count):
            pos += -pos % 4
            n = u32.unpack_from(data, 4 + pos)[0]
            if n < 1 or data[4 + pos + 4 + n - 1] != 0:
                raise CdrError("a joint name is not a terminated string")
            names.append(bytes(data[4 + pos + 4:4 + pos + 4 + n - 1]).decode())
            pos += 4 + n
        pos += -pos % 4
        npoints = u32.unpack_from(data, 4 + pos)[0]
        pos += 4
        if 4 + pos + 24 * npoints > len(data):  # 4 counts and a duration at least, each point
            raise CdrError(f"{npoints} points announced in {len(data)} bytes")
        points = _one_joint_points(data, pos, npoints, e)
        if points is not None:
            return stamp, names, points
        points = []
        for _ in range(npoints):
            seqs = []
            for _ in range(4):
                values, pos = _doubles(data, pos, e, u32)
                seqs.append(values)
            pos += -pos % 4
            sec = i32.unpack_from(data, 4 + pos)[0]
            nsec = u32.unpack_from(data, 8 + pos)[0]
            pos += 8
            points.append((*seqs, sec * 1_000_000_000 + nsec))
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise CdrError(f"not a serialized trajectory_msgs/JointTrajectory: {exc}") from None
    return stamp, names, points


def _one_joint_points(data: bytes, pos: int, npoints: int, e: str) -> list[tuple] | None:
    """
    Read at once ``npoints`` points of one position, velocity and acceleration and no effort.

    The layout a reference chunk has (docs/interfaces.md), read with one precompiled struct
    instead of point by point (about 20x faster for 100 points). Return None when the bytes
    are not of that layout (another count, too short): the caller reads them point by point.
    """
    key = (e, npoints, pos % 8)
    fixed = _POINTS.get(key)
    if fixed is None:
        fmt, p = [e], pos
        for _ in range(npoints):
            for _ in range(3):  # float64[1]: its count, then the double at an 8-aligned offset
                fmt.append("I" if p % 8 == 4 else "I4x")
                p += 4 if p % 8 == 4 else 8
                fmt.append("d")
                p += 8
            fmt.append("Ii")  # no effort, then time_from_start: sec, nanosec
            fmt.append("I")
            p += 12
        fixed = (struct.Struct("".join(fmt)), p - pos)
        if len(_POINTS) < 64:
            _POINTS[key] = fixed
    layout, size = fixed
    if 4 + pos + size > len(data):
        return None
    v = layout.unpack_from(data, 4 + pos)
    if v[0::9].count(1) + v[2::9].count(1) + v[4::9].count(1) + v[6::9].count(0) != 4 * npoints:
        return None
    return [
        ([v[i + 1]], [v[i + 3]], [v[i + 5]], [], v[i + 7] * 1_000_000_000 + v[i + 8])
        for i in range(0, 9 * npoints, 9)
    ]


_POINTS: dict = {}  # (byte order, points, offset mod 8) -> (struct, bytes)


def _doubles(data: bytes, pos: int, e: str, u32: struct.Struct) -> tuple[list[float], int]:
    """Read a ``float64[]`` at payload offset pos (byte order e); return it and the next pos."""
    pos += -pos % 4
    count = u32.unpack_from(data, 4 + pos)[0]
    pos += 4
    if not count:
        return [], pos
    pos += -pos % 8
    return list(struct.unpack_from(f"{e}{count}d", data, 4 + pos)), pos + 8 * count


_U32_LE, _I32_LE = struct.Struct("<I"), struct.Struct("<i")
_U32_BE, _I32_BE = struct.Struct(">I"), struct.Struct(">i")
