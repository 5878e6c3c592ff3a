"""Vectorized CDR (little-endian, XCDR1 as ROS 2 uses it) for messages of one fixed layout.

A message whose strings and sequence lengths do not change between instances (a JointState
named ``["knee"]`` with one position, an Imu with frame ``imu``) has the same bytes everywhere
except at its numeric fields. :class:`FixedLayout` walks the message definition of a typestore
for one instance and records where every numeric leaf lies (``offset``, dtype, count), where
the *structural* bytes lie (string lengths and contents, sequence counts) and, implicitly, that
the rest is alignment padding. With it, ``n`` messages are

* packed from numpy columns into an ``(n, size)`` byte array (row ``i`` = message ``i``), and
* unpacked from such an array back into numpy columns, after checking that every row has the
  same structural bytes (padding is ignored: ``rclpy`` leaves it uninitialised).

Both cost a few nanoseconds per message instead of the microseconds of a per-message
serializer; the bytes equal rosbags' ``serialize_cdr`` of the same messages (tested).
"""
from dataclasses import dataclass

import numpy as np

_BASE_DTYPES = {
    'bool': '<u1', 'byte': '<u1', 'char': '<u1', 'uint8': '<u1', 'int8': '<i1',
    'uint16': '<u2', 'int16': '<i2', 'uint32': '<u4', 'int32': '<i4',
    'uint64': '<u8', 'int64': '<i8', 'float32': '<f4', 'float64': '<f8',
}
_ENCAPSULATION_LE = b'\x00\x01\x00\x00'   # CDR_LE, no options
_HEADER_BYTES = 4                         # the encapsulation header precedes the aligned payload
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4   # rosbags Nodetype values


class LayoutError(ValueError):
    """The message has a field kind this module does not lay out (e.g. a wide string)."""


@dataclass(frozen=True)
class Leaf:
    """A numeric field: ``count`` values of ``dtype`` starting at byte ``offset`` of the message."""
    offset: int
    dtype: np.dtype
    count: int        # 1 for a scalar, else the array or sequence length
    is_array: bool    # an array or sequence field (unpacked as (n, count)), else a scalar


class FixedLayout:
    """Byte layout of ``msgtype`` for messages shaped like ``template`` (same strings and lengths).

    ``leaves`` maps dotted field paths (``'header.stamp.sec'``, ``'angular_velocity.y'``,
    ``'position'``) to :class:`Leaf`; ``structure`` lists ``(offset, bytes)`` that every message of
    this layout carries (encapsulation header, string lengths and contents, sequence counts).
    """

    def __init__(self, typestore, msgtype: str, template):
        self.msgtype = msgtype
        self.leaves: dict[str, Leaf] = {}
        self.structure: list[tuple[int, bytes]] = [(0, _ENCAPSULATION_LE)]
        self._typestore = typestore
        self._pos = 0
        self._walk_message(msgtype, template, '')
        self.size = _HEADER_BYTES + self._pos
        self.template = np.frombuffer(bytes(typestore.serialize_cdr(template, msgtype)), np.uint8)
        if self.template.size != self.size:   # pragma: no cover - would be a bug in the walker
            raise LayoutError(f'{msgtype}: walked {self.size} bytes, serializer wrote '
                              f'{self.template.size}')

    # --- layout walk --------------------------------------------------------------------------
    def _align(self, size: int) -> None:
        self._pos += -self._pos % size

    def _add_structure(self, data: bytes) -> None:
        self.structure.append((_HEADER_BYTES + self._pos, data))
        self._pos += len(data)

    def _add_count(self, count: int) -> None:
        self._align(4)
        self._add_structure(np.uint32(count).astype('<u4').tobytes())

    def _add_string(self, text: str) -> None:
        data = text.encode() + b'\x00'
        self._add_count(len(data))
        self._add_structure(data)

    def _add_leaf(self, path: str, type_name: str, count: int, is_array: bool) -> None:
        dtype = np.dtype(_BASE_DTYPES[type_name])
        if count:
            self._align(dtype.itemsize)
        self.leaves[path] = Leaf(_HEADER_BYTES + self._pos, dtype, count, is_array)
        self._pos += dtype.itemsize * count

    def _walk_message(self, msgtype: str, value, prefix: str) -> None:
        for name, desc in self._typestore.fielddefs[msgtype][1]:
            self._walk_field(prefix + name, desc, getattr(value, name))

    def _walk_field(self, path: str, desc, value) -> None:
        kind, rest = desc
        if kind == _BASE:
            self._walk_base(path, rest[0], value)
        elif kind == _NAME:
            self._walk_message(rest, value, path + '.')
        elif kind in (_ARRAY, _SEQUENCE):
            elem, _ = rest
            if kind == _SEQUENCE:
                self._add_count(len(value))
            if elem[0] == _BASE and elem[1][0] in _BASE_DTYPES:
                self._add_leaf(path, elem[1][0], len(value), True)
            else:
                for i, item in enumerate(value):
                    self._walk_field(f'{path}[{i}]', elem, item)
        else:   # pragma: no cover - rosbags has no other node kinds in message fields
            raise LayoutError(f'{self.msgtype}: unsupported field kind {kind} at {path}')

    def _walk_base(self, path: str, type_name: str, value) -> None:
        if type_name == 'string':
            self._add_string(value)
        elif type_name in _BASE_DTYPES:
            self._add_leaf(path, type_name, 1, False)
        else:
            raise LayoutError(f'{self.msgtype}: field {path} of type {type_name} is not supported')

    # --- vectorized (de)serialization ---------------------------------------------------------
    def pack(self, n: int, columns: dict) -> np.ndarray:
        """``(n, size)`` uint8 array of ``n`` messages: the template with ``columns`` written in.

        ``columns`` maps leaf paths to values: shape ``(n,)`` for a scalar leaf or an array leaf
        of one element, ``(n, count)`` for an array leaf, or anything that broadcasts to that (a
        constant, one ``(count,)`` row). Leaves not named keep the template's values.
        """
        rows = np.tile(self.template, (n, 1))
        for path, values in columns.items():
            leaf = self.leaves[path]
            values = np.asarray(values, dtype=leaf.dtype)
            if values.ndim == 1 and (not leaf.is_array or leaf.count == 1):
                values = values[:, None]   # one value per row
            values = np.ascontiguousarray(np.broadcast_to(values, (n, leaf.count)))
            end = leaf.offset + leaf.dtype.itemsize * leaf.count
            rows[:, leaf.offset:end] = values.view(np.uint8).reshape(n, end - leaf.offset)
        return rows

    def matches(self, rows: np.ndarray) -> bool:
        """Whether every row of an ``(n, size)`` uint8 array has this layout's structural bytes."""
        if rows.ndim != 2 or rows.shape[1] != self.size:
            return False
        return bool(self.matching(rows).all())

    def matching(self, rows: np.ndarray) -> np.ndarray:
        """Per row of an ``(n, size)`` uint8 array: whether it has this layout's structural bytes."""
        ok = np.ones(len(rows), bool)
        for off, data in self.structure:
            ok &= (rows[:, off:off + len(data)] == np.frombuffer(data, np.uint8)).all(axis=1)
        return ok

    def unpack(self, rows: np.ndarray, path: str) -> np.ndarray:
        """Values of leaf ``path`` in every row: ``(n,)`` for a scalar, ``(n, count)`` for an array."""
        leaf = self.leaves[path]
        end = leaf.offset + leaf.dtype.itemsize * leaf.count
        values = np.ascontiguousarray(rows[:, leaf.offset:end]).view(leaf.dtype)
        return values if leaf.is_array else values[:, 0]


def rows_of(messages: list, size: int) -> np.ndarray:
    """Stack equal-length raw messages (bytes-like) into an ``(n, size)`` uint8 array."""
    return np.frombuffer(b''.join(messages), np.uint8).reshape(len(messages), size)
