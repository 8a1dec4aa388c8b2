"""Hand-written protobuf encoders for the few Foxglove messages a flight log writes per tick.

Why not the SDK's message classes: building ``FrameTransform(timestamp=Timestamp(...),
translation=Vector3(...), ...)`` costs 3-4 µs of Python object construction per message, more
than the rest of the logging; these encoders pack the same bytes with one ``struct.pack`` and
constant prefixes (frame names, colours and model geometry never change within a channel).
The schemas written to the file are still the SDK's own (``foxglove.messages.X.get_schema()``),
so readers decode exactly the official ``foxglove.*`` definitions. Field numbers come from
those schemas; ``tests/test_log.py`` checks every encoder against the SDK's encoding.

Wire format reminders: a field key is ``number << 3 | wire type`` (0 varint, 1 64-bit,
2 length-delimited); fields may appear in any order; a proto3 scalar equal to zero may be
omitted.
"""

from __future__ import annotations

import re
import struct
from typing import Any, Sequence

_D = struct.Struct("<d")
# Vector3 / Point3 body (x=1, y=2, z=3 as doubles): 27 bytes.
_VEC3 = struct.Struct("<BdBdBd")
# Quaternion body (x=1..w=4): 36 bytes.
_QUAT = struct.Struct("<BdBdBdBd")


_SMALL = tuple(bytes((i,)) for i in range(128))


def varint(value: int) -> bytes:
    if 0 <= value < 0x80:  # lengths and keys: almost every call
        return _SMALL[value]
    if value < 0:
        raise ValueError("negative varint")
    if value < 0x4000:
        return bytes(((value & 0x7F) | 0x80, value >> 7))
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def key(number: int, wire: int) -> bytes:
    return varint(number << 3 | wire)


_LEN_KEYS = tuple(bytes(((n << 3 | 2),)) for n in range(16))  # one-byte keys, fields 0..15


def len_field(number: int, payload: bytes) -> bytes:
    k = _LEN_KEYS[number] if number < 16 else key(number, 2)
    return k + varint(len(payload)) + payload


def int_field(number: int, value: int) -> bytes:
    return key(number, 0) + varint(value)


def double_field(number: int, value: float) -> bytes:
    return key(number, 1) + _D.pack(value)


def vec3(x: float, y: float, z: float) -> bytes:
    return _VEC3.pack(0x09, x, 0x11, y, 0x19, z)


def quat(x: float, y: float, z: float, w: float) -> bytes:
    return _QUAT.pack(0x09, x, 0x11, y, 0x19, z, 0x21, w)


def colour(r: float, g: float, b: float, a: float) -> bytes:
    return _QUAT.pack(0x09, r, 0x11, g, 0x19, b, 0x21, a)  # Color: r=1, g=2, b=3, a=4


IDENTITY_QUAT = quat(0.0, 0.0, 0.0, 1.0)


def pose(x: float, y: float, z: float, orientation: bytes = IDENTITY_QUAT) -> bytes:
    """Pose body: position=1 (Vector3), orientation=2 (Quaternion)."""
    return len_field(1, vec3(x, y, z)) + len_field(2, orientation)


def timestamp(ns: int) -> bytes:
    """google.protobuf.Timestamp body: seconds=1, nanos=2 (zeros omitted)."""
    sec, nsec = divmod(ns, 1_000_000_000)
    out = b""
    if sec:
        out += b"\x08" + varint(sec)
    if nsec:
        out += b"\x10" + varint(nsec)
    return out


class TimestampFields:
    """The timestamp as field 1 (FrameTransform, SceneEntity, Log...) and as field 6
    (LocationFix), for one instant; caches the varints because at 50 Hz the seconds change
    once a second and the nanoseconds repeat every second."""

    __slots__ = ("_sec", "_sec_bytes", "_nsec")

    def __init__(self) -> None:
        self._sec = -1
        self._sec_bytes = b""
        self._nsec: dict[int, bytes] = {}

    def fields(self, ns: int) -> tuple[bytes, bytes]:
        sec, nsec = divmod(ns, 1_000_000_000)
        if sec != self._sec:
            self._sec = sec
            self._sec_bytes = b"\x08" + varint(sec) if sec else b""
        nb = self._nsec.get(nsec)
        if nb is None:
            if len(self._nsec) >= 4096:  # odd time steps: keep the cache bounded
                self._nsec.clear()
            nb = self._nsec[nsec] = b"\x10" + varint(nsec) if nsec else b""
        body = self._sec_bytes + nb
        n = _SMALL[len(body)]  # at most 11 bytes
        return b"\x0a" + n + body, b"\x32" + n + body


class FrameTransformEncoder:
    """foxglove.FrameTransform: timestamp=1, parent_frame_id=2, child_frame_id=3,
    translation=4 (Vector3, 27 bytes), rotation=5 (Quaternion, 36 bytes)."""

    __slots__ = ("_frames", "_pack")

    def __init__(self, parent: str, child: str) -> None:
        self._frames = len_field(2, parent.encode()) + len_field(3, child.encode())
        # translation and rotation bodies are fixed-size: their keys and lengths are constants.
        self._pack = struct.Struct("<BB" + "BdBdBd" + "BB" + "BdBdBdBd").pack

    def encode(self, ts_field: bytes, x: float, y: float, z: float,
               qx: float, qy: float, qz: float, qw: float) -> bytes:
        """``ts_field`` is :func:`timestamp_field` (shared by every message of one tick)."""
        return ts_field + self._frames + self._pack(
            0x22, 27, 0x09, x, 0x11, y, 0x19, z,
            0x2A, 36, 0x09, qx, 0x11, qy, 0x19, qz, 0x21, qw)


def timestamp_field(number: int, ns: int) -> bytes:
    return len_field(number, timestamp(ns))


class LocationFixEncoder:
    """foxglove.LocationFix: latitude=1, longitude=2, altitude=3, (position_covariance=4 and
    position_covariance_type=5 left empty = unknown), timestamp=6, frame_id=7, color=8,
    heading=10 (radians clockwise from north, as the schema defines it)."""

    __slots__ = ("_const", "_pack")

    def __init__(self, frame: str, rgba: Sequence[float]) -> None:
        self._const = len_field(7, frame.encode()) + len_field(8, colour(*rgba))
        self._pack = struct.Struct("<BdBdBdBd").pack

    def encode(self, ts6_field: bytes, latitude_deg: float, longitude_deg: float,
               altitude_m: float, heading_rad: float) -> bytes:
        """``ts6_field`` is ``timestamp_field(6, ns)``."""
        return ts6_field + self._const + self._pack(0x09, latitude_deg, 0x11, longitude_deg,
                                                    0x19, altitude_m, 0x51, heading_rad)


# ------------------------------------------------------------------------- SceneUpdate parts

def scene_entity(ts_field: bytes, body: bytes) -> bytes:
    """One ``entities`` (=2) element of a SceneUpdate: SceneEntity with timestamp=1 + body."""
    return b"\x12" + varint(len(ts_field) + len(body)) + ts_field + body


def entity_head(frame: str, entity_id: str, frame_locked: bool) -> bytes:
    """SceneEntity frame_id=2, id=3, frame_locked=5 (lifetime=4 omitted: forever)."""
    out = len_field(2, frame.encode()) + len_field(3, entity_id.encode())
    return out + (b"\x28\x01" if frame_locked else b"")


def cube(position: Sequence[float], size: Sequence[float], rgba: Sequence[float]) -> bytes:
    """SceneEntity.cubes (=8) element: CubePrimitive pose=1, size=2, color=3."""
    return len_field(8, len_field(1, pose(*position)) + len_field(2, vec3(*size))
                     + len_field(3, colour(*rgba)))


class SphereEncoder:
    """Spheres of one size and colour at varying positions (see :func:`sphere`)."""

    __slots__ = ("_head", "_tail")

    def __init__(self, diameter_m: float, rgba: Sequence[float]) -> None:
        self._tail = (len_field(2, vec3(diameter_m, diameter_m, diameter_m))
                      + len_field(3, colour(*rgba)))
        body_len = 2 + 67 + len(self._tail)  # pose field: key, length 67, Vector3 + Quaternion
        self._head = key(9, 2) + varint(body_len) + b"\x0a\x43\x0a\x1b"

    def encode(self, x: float, y: float, z: float) -> bytes:
        return (self._head + _VEC3.pack(0x09, x, 0x11, y, 0x19, z) + b"\x12\x24" + IDENTITY_QUAT
                + self._tail)


def sphere(position: Sequence[float], diameter_m: float, rgba: Sequence[float]) -> bytes:
    """SceneEntity.spheres (=9) element: SpherePrimitive pose=1, size=2, color=3."""
    return len_field(9, len_field(1, pose(*position))
                     + len_field(2, vec3(diameter_m, diameter_m, diameter_m))
                     + len_field(3, colour(*rgba)))


def arrow(position: Sequence[float], shaft_length_m: float, shaft_diameter_m: float,
          head_length_m: float, head_diameter_m: float, rgba: Sequence[float]) -> bytes:
    """SceneEntity.arrows (=7) element: ArrowPrimitive pose=1, shaft_length=2,
    shaft_diameter=3, head_length=4, head_diameter=5, color=6 (points along +x)."""
    return len_field(7, len_field(1, pose(*position)) + double_field(2, shaft_length_m)
                     + double_field(3, shaft_diameter_m) + double_field(4, head_length_m)
                     + double_field(5, head_diameter_m) + len_field(6, colour(*rgba)))


def point3_field(x: float, y: float, z: float) -> bytes:
    """LinePrimitive.points (=5) element."""
    return b"\x2a\x1b" + vec3(x, y, z)


class LineStripEncoder:
    """Line strips of one thickness and colour (see :func:`line_strip`)."""

    __slots__ = ("_fixed",)

    def __init__(self, thickness_px: float, rgba: Sequence[float]) -> None:
        self._fixed = (len_field(2, pose(0.0, 0.0, 0.0)) + double_field(3, thickness_px)
                       + b"\x20\x01" + len_field(6, colour(*rgba)))

    def encode(self, points_fields: Sequence[bytes]) -> bytes:
        body = self._fixed + b"".join(points_fields)  # field order is free in protobuf
        return b"\x5a" + varint(len(body)) + body  # lines = 11, wire type 2


def line_strip(points_fields: Sequence[bytes], thickness_px: float, rgba: Sequence[float]) -> bytes:
    """SceneEntity.lines (=11) element: LinePrimitive type=1 (0 = LINE_STRIP, omitted),
    pose=2 (identity), thickness=3, scale_invariant=4, points=5, color=6."""
    body = (len_field(2, pose(0.0, 0.0, 0.0)) + double_field(3, thickness_px) + b"\x20\x01"
            + b"".join(points_fields) + len_field(6, colour(*rgba)))
    return len_field(11, body)


def deletion(ts_field: bytes, entity_id: str) -> bytes:
    """SceneUpdate.deletions (=1) element: SceneEntityDeletion timestamp=1,
    type=2 (0 = MATCHING_ID, omitted), id=3."""
    return len_field(1, ts_field + len_field(3, entity_id.encode()))


# ------------------------------------------------------------------------- flat double messages
#
# Foxglove plots any numeric field of any decodable message; a message of named ``double``
# fields is the cheapest thing to encode from Python (tags are constants, one struct.pack)
# and carries its own schema (a FileDescriptorSet) so every reader can decode it. The
# descriptor is encoded here too, to avoid a dependency on the ``protobuf`` package.

_IDENT = re.compile(r"[^A-Za-z0-9_]")


def field_name(name: str) -> str:
    """A protobuf field name for a value key (``e_d_m`` stays, ``a.b`` -> ``a_b``)."""
    out = _IDENT.sub("_", name)
    if not out or out[0].isdigit():
        out = "v_" + out
    return out


def double_message_descriptor(full_name: str, fields: Sequence[str]) -> bytes:
    """FileDescriptorSet (serialized) of ``message <name> { double f1 = 1; ... }``, proto3."""
    package, _, message = full_name.rpartition(".")
    field_protos = b""
    for number, name in enumerate(fields, start=1):
        # FieldDescriptorProto: name=1, number=3, label=4 (1=optional), type=5 (1=double),
        # json_name=10.
        fd = (len_field(1, name.encode()) + int_field(3, number) + int_field(4, 1)
              + int_field(5, 1) + len_field(10, name.encode()))
        field_protos += len_field(2, fd)
    descriptor = len_field(1, message.encode()) + field_protos  # DescriptorProto
    file_proto = (len_field(1, f"{full_name.replace('.', '/')}.proto".encode())
                  + len_field(2, package.encode())
                  + len_field(4, descriptor)
                  + len_field(12, b"proto3"))
    return len_field(1, file_proto)  # FileDescriptorSet.file


# Field numbers this encoder writes with a tag of at most two bytes (wire type 1)
MAX_DOUBLE_FIELDS = 2047


class DoubleRecord:
    """Encoder of one flat message of ``double`` fields, in a fixed field order (at most
    :data:`MAX_DOUBLE_FIELDS`)."""

    __slots__ = ("name", "fields", "_struct", "_args", "schema_data")

    def __init__(self, name: str, fields: Sequence[str]) -> None:
        fields = tuple(fields)
        if len(set(fields)) != len(fields):
            dup = sorted({f for f in fields if fields.count(f) > 1})
            raise ValueError(f"duplicate field names in {name}: {dup}")
        self.name = name
        self.fields = fields
        # Tag of field n, wire type 1 (64-bit): one byte up to n=15, two bytes up to 2047.
        fmt = ["<"]
        self._args: list[Any] = []
        for number in range(1, len(fields) + 1):
            tag = number << 3 | 1
            if tag < 0x80:
                fmt.append("Bd")
                self._args += [tag, 0.0]
            elif tag < 0x4000:
                fmt.append("Hd")  # little-endian H = first varint byte, then the second
                self._args += [((tag & 0x7F) | 0x80) | ((tag >> 7) << 8), 0.0]
            else:
                raise ValueError(f"{name}: too many fields ({len(fields)})")
        self._struct = struct.Struct("".join(fmt))
        self.schema_data = double_message_descriptor(name, fields)

    def encode(self, values: Sequence[float]) -> bytes:
        args = self._args
        args[1::2] = values  # raises ValueError if the length is wrong
        return self._struct.pack(*args)


# ------------------------------------------------------------------------- reading them back

def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def _iter_fields(buf: bytes):
    """(number, wire type, value) of a serialized message; value is bytes for wire 1/2/5."""
    pos, end = 0, len(buf)
    while pos < end:
        k, pos = _read_varint(buf, pos)
        number, wire = k >> 3, k & 7
        if wire == 0:
            value, pos = _read_varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos:pos + 8], pos + 8
        elif wire == 2:
            n, pos = _read_varint(buf, pos)
            value, pos = buf[pos:pos + n], pos + n
        elif wire == 5:
            value, pos = buf[pos:pos + 4], pos + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        if pos > end:
            raise ValueError("truncated message")
        yield number, wire, value


class DoubleRecordDecoder:
    """Decoder of a flat message of doubles from its FileDescriptorSet (any such schema, not
    only ours: fields are found by number, unknown or non-double fields are skipped)."""

    def __init__(self, name: str, schema_data: bytes) -> None:
        package, _, message = name.rpartition(".")
        self.fields: dict[int, str] = {}
        for n, _, file_proto in _iter_fields(schema_data):
            if n != 1:
                continue
            pkg = ""
            types = []
            for fn, _, v in _iter_fields(file_proto):
                if fn == 2:
                    pkg = v.decode()
                elif fn == 4:
                    types.append(v)
            if pkg != package:
                continue
            for t in types:
                tname, tfields = "", {}
                for fn, _, v in _iter_fields(t):
                    if fn == 1:
                        tname = v.decode()
                    elif fn == 2:
                        f = {1: "", 3: 0, 5: 0}
                        for n2, _, v2 in _iter_fields(v):
                            if n2 == 1:
                                f[1] = v2.decode()
                            elif n2 in (3, 5):
                                f[n2] = v2
                        if f[5] == 1:  # TYPE_DOUBLE
                            tfields[f[3]] = f[1]
                if tname == message:
                    self.fields = tfields
        if not self.fields:
            raise ValueError(f"no message {name} of double fields in its schema")
        self.names = tuple(self.fields[k] for k in sorted(self.fields))

    def decode(self, data: bytes) -> dict[str, float]:
        out = {}
        fields = self.fields
        for number, wire, value in _iter_fields(data):
            name = fields.get(number)
            if name is not None and wire == 1:
                out[name] = _D.unpack(value)[0]
        return out
