"""The byte level of rlbench protocol v1 (SPEC.md, "Wire format").

A message is a msgpack map with string keys. Over a byte stream (a pipe, a TCP socket)
each message travels as one frame: a 4-byte big-endian unsigned length, then that many
bytes of msgpack. Numeric arrays travel as msgpack extension type 1 ("ndarray"):

    byte 0      dtype code (see DTYPE_CODES)
    byte 1      ndim (0..32)
    bytes 2-3   zero (reserved)
    4*ndim      each dimension as a little-endian uint32
    padding     zero bytes up to a multiple of 8
    data        the elements, little-endian, C order

Decoded arrays are read-only numpy views of the received bytes: no per-element work.
"""

from __future__ import annotations

import builtins
import io
import math
import os
import struct
import threading
from dataclasses import dataclass
from typing import Protocol

import msgpack
import numpy as np

from rlbench.protocol.errors import ConnectionClosed, FrameTooLarge, MalformedMessage, TruncatedFrame

PROTOCOL_VERSIONS = (1,)
"""Protocol versions this library speaks, newest last."""

MAX_FRAME_BYTES = 64 * 1024 * 1024
"""Largest frame body a v1 peer must accept (64 MiB). Larger prefixes are refused."""

MAX_REQUEST_VALUES = 2**18
"""Most msgpack values a request may hold, containers and their elements alike (SPEC.md 3.1)."""
MAX_REQUEST_MAPS = 1024
"""Most maps a request may hold, itself included (SPEC.md 3.1)."""

FRAME_HEADER = struct.Struct(">I")

NDARRAY_EXT = 1
MAX_NDIM = 32
MAX_NDARRAY_BYTES = 2**63 - 1
"""Bound on itemsize times the product of an ndarray's non-zero dimensions, even with no elements (SPEC.md 3.2)."""

DTYPE_CODES: dict[str, int] = {
    "bool": 1,
    "int8": 2,
    "uint8": 3,
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float32": 10,
    "float64": 11,
}
_DTYPE_BY_CODE = {code: np.dtype(name).newbyteorder("<") for name, code in DTYPE_CODES.items()}
_CODE_BY_DTYPE = {dtype: code for code, dtype in _DTYPE_BY_CODE.items()}


def _padded(length: int) -> int:
    return (length + 7) & ~7


# One header layout per ndim: dtype code, ndim, 2 reserved bytes, the dimensions, zero padding.
_HEADERS = [struct.Struct(f"<BBxx{ndim}I{_padded(4 + 4 * ndim) - 4 - 4 * ndim}x") for ndim in range(MAX_NDIM + 1)]
_SHAPES = [struct.Struct(f"<{ndim}I") for ndim in range(MAX_NDIM + 1)]

MAX_CACHED_HEADERS = 256
"""Headers each direction remembers (a session sends and receives the same few shapes over and
over); past this many the memory is cleared, so a peer sending ever new shapes costs no memory."""
_encoded_headers: dict[tuple[int, tuple[int, ...]], bytes] = {}
_decoded_headers: dict[bytes, tuple[np.dtype, tuple[int, ...], int, int]] = {}


def _remember(cache: dict, key, value) -> None:
    if len(cache) >= MAX_CACHED_HEADERS:
        cache.clear()
    cache[key] = value


def ndarray_to_ext(array: np.ndarray) -> msgpack.ExtType:
    """Encode a numpy array as the v1 ndarray extension."""
    code = _CODE_BY_DTYPE.get(array.dtype)
    if code is None:  # a big-endian array, or a dtype that cannot travel
        if array.dtype.name not in DTYPE_CODES:
            raise TypeError(f"dtype {array.dtype} cannot travel; use one of {sorted(DTYPE_CODES)}")
        array = array.astype(array.dtype.newbyteorder("<"))
        code = DTYPE_CODES[array.dtype.name]
    key = (code, array.shape)
    header = _encoded_headers.get(key)
    if header is None:
        if array.ndim > MAX_NDIM:
            raise TypeError(f"arrays of more than {MAX_NDIM} dimensions cannot travel")
        header = _HEADERS[array.ndim].pack(code, array.ndim, *array.shape)
        _remember(_encoded_headers, key, header)
    # The data joins the header in one copy (tobytes would make a second); C order, as on the wire.
    data = array if array.flags.c_contiguous else np.ascontiguousarray(array)
    # ExtType's own constructor re-checks in Python what holds here (an int code, bytes data)
    # and costs more than the rest of the encoding of a small array.
    return tuple.__new__(msgpack.ExtType, (NDARRAY_EXT, b"".join((header, data.data))))


def ndarray_from_ext(payload: bytes) -> np.ndarray:
    """Decode the v1 ndarray extension; raises ValueError on any inconsistency.

    The result is a read-only view of `payload` (no copy). This runs for every array of every
    message: a header seen before is not parsed again, and the checks are bytes operations.
    """
    ndim = payload[1] if len(payload) > 1 else 0
    header = payload[: _padded(4 + 4 * ndim)]
    layout = _decoded_headers.get(header)
    if layout is None:
        layout = _parse_header(payload)
        _remember(_decoded_headers, header, layout)
    dtype, shape, data_offset, data_length = layout
    if len(payload) - data_offset != data_length:
        raise ValueError(f"ndarray of shape {shape} and dtype {dtype.name} has the wrong data length")
    if dtype.kind == "b" and payload[data_offset:].translate(None, b"\0\1"):
        raise ValueError("bool ndarray elements must be 0 or 1")
    return np.ndarray(shape, dtype, payload, data_offset)


def _parse_header(payload: bytes) -> tuple[np.dtype, tuple[int, ...], int, int]:
    """An ndarray extension's (dtype, shape, data offset, data length); ValueError unless the header is valid."""
    if len(payload) < 4:
        raise ValueError("ndarray extension shorter than its 4-byte header")
    code, ndim = payload[0], payload[1]
    dtype = _DTYPE_BY_CODE.get(code)
    if dtype is None:
        raise ValueError(f"unknown ndarray dtype code {code}")
    if ndim > MAX_NDIM or payload[2] or payload[3]:
        raise ValueError("ndarray header has ndim > 32 or non-zero reserved bytes")
    data_offset = _padded(4 + 4 * ndim)
    if len(payload) < data_offset:
        raise ValueError("ndarray extension shorter than its shape")
    if payload[4 + 4 * ndim : data_offset].strip(b"\0"):
        raise ValueError("ndarray header padding is not zero")
    shape = _SHAPES[ndim].unpack_from(payload, 4)
    if dtype.itemsize * math.prod(dim for dim in shape if dim) > MAX_NDARRAY_BYTES:
        raise ValueError(f"ndarray of shape {shape} and dtype {dtype.name} is too large for any machine")
    return dtype, shape, data_offset, math.prod(shape) * dtype.itemsize  # exact: Python integers do not overflow


@dataclass(frozen=True)
class Extension:
    """A msgpack extension this protocol version does not define, kept opaque (SPEC.md 3.2)."""

    code: int
    data: bytes


def _default(value):
    if isinstance(value, np.ndarray):
        return ndarray_to_ext(value)
    if isinstance(value, Extension):
        return msgpack.ExtType(value.code, value.data)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    raise TypeError(f"cannot encode {type(value).__name__}")


def _ext_hook(code: int, payload: bytes):
    if code == NDARRAY_EXT:
        return ndarray_from_ext(payload)
    return Extension(code, payload)


def _map(pairs: list[tuple]) -> dict:
    """Build a decoded map; keys must be distinct str (msgpack itself also allows bin and repeats)."""
    result = dict(pairs)
    if len(result) != len(pairs):
        raise ValueError("map keys must be distinct strings")
    for key in result:
        if type(key) is not str:
            raise ValueError("map keys must be distinct strings")
    return result


_packers = threading.local()


def encode(message: dict) -> bytes:
    """Encode one message as msgpack (no frame header)."""
    packer = getattr(_packers, "packer", None)
    if packer is None:  # one per thread: making a Packer costs as much as packing a small message
        packer = _packers.packer = msgpack.Packer(default=_default, use_bin_type=True)
    return packer.pack(message)


def decode(body: bytes, bounded: bool = False) -> dict:
    """Decode one message body; raises MalformedMessage unless it is a map with a str `type`.

    `bounded` applies the bounds on requests (SPEC.md 3.1): at most MAX_REQUEST_VALUES msgpack
    values (each container and each of its elements counts one) and MAX_REQUEST_MAPS maps, so
    that decoding a hostile body allocates, and takes, a bounded amount whatever its size.
    """
    # Every msgpack value takes at least a byte, so a body this short is within both bounds.
    bounded = bounded and len(body) > MAX_REQUEST_MAPS
    bounds = _RequestBounds() if bounded else None
    limit = MAX_REQUEST_VALUES if bounded else -1
    try:
        message = msgpack.unpackb(
            body,
            ext_hook=_ext_hook,
            raw=False,
            object_pairs_hook=_map if bounds is None else bounds.map,
            list_hook=None if bounds is None else bounds.list,
            max_array_len=limit,
            max_map_len=limit,
        )
    except Exception as exc:  # msgpack raises several unrelated types for bad bytes
        raise MalformedMessage(f"the frame body is not a valid message: {exc}") from None
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        raise MalformedMessage("a message must be a msgpack map with a string 'type' field")
    return message


class _RequestBounds:
    """Counts a request's values and maps as msgpack finishes each container; stops past the bounds."""

    __slots__ = ("maps", "values")

    def __init__(self):
        self.values, self.maps = 1, 0  # the top-level value

    def list(self, items: list) -> list:
        self.values += len(items)
        if self.values > MAX_REQUEST_VALUES:
            raise ValueError(f"a request may hold at most {MAX_REQUEST_VALUES} msgpack values")
        return items

    def map(self, pairs: builtins.list[tuple]) -> dict:  # `list` here is the method above
        self.values += 2 * len(pairs)
        self.maps += 1
        if self.values > MAX_REQUEST_VALUES or self.maps > MAX_REQUEST_MAPS:
            raise ValueError(
                f"a request may hold at most {MAX_REQUEST_VALUES} msgpack values and {MAX_REQUEST_MAPS} maps"
            )
        return _map(pairs)


def frame_header(body: bytes) -> bytes:
    """The length prefix of a message body; FrameTooLarge past MAX_FRAME_BYTES."""
    if len(body) > MAX_FRAME_BYTES:
        raise FrameTooLarge(f"message of {len(body)} bytes exceeds the {MAX_FRAME_BYTES}-byte frame limit")
    return FRAME_HEADER.pack(len(body))


def frame(body: bytes) -> bytes:
    """Prefix a message body with its length."""
    return frame_header(body) + body


class Transport(Protocol):
    """What sessions need from a transport: whole message bodies in, whole bodies out."""

    def send(self, body: bytes) -> None:
        """Send one message body; raises ConnectionClosed if the peer is gone."""

    def recv(self) -> bytes | None:
        """Receive one message body; None when the peer closed cleanly."""

    def close(self) -> None:
        """Release the connection; idempotent."""


class StreamTransport:
    """Frames over a pair of file descriptors (pipes, or the two ends of a socket).

    `recv` returns None on a clean end of stream (between frames), raises TruncatedFrame if
    the stream ends inside a frame, and FrameTooLarge (without reading the body) if the
    length prefix exceeds `max_frame`.
    """

    def __init__(self, read_fd: int, write_fd: int, max_frame: int = MAX_FRAME_BYTES):
        self._reader = open(read_fd, "rb", buffering=io.DEFAULT_BUFFER_SIZE, closefd=True)
        self._write_fd = write_fd
        self.max_frame = max_frame

    def recv(self) -> bytes | None:
        header = self._reader.read(FRAME_HEADER.size)
        if not header:
            return None
        if len(header) < FRAME_HEADER.size:
            raise TruncatedFrame("stream ended inside a frame header")
        (length,) = FRAME_HEADER.unpack(header)
        if length > self.max_frame:
            raise FrameTooLarge(f"frame of {length} bytes exceeds the {self.max_frame}-byte limit")
        body = self._reader.read(length)
        if len(body) < length:
            raise TruncatedFrame(f"stream ended {length - len(body)} bytes before the end of a frame")
        return body

    def send(self, body: bytes) -> None:
        if self._write_fd < 0:
            raise ConnectionClosed("the transport is closed")
        header = frame_header(body)
        try:  # header and body in one system call, without copying them into one buffer first
            written = os.writev(self._write_fd, (header, body))
            if written < len(header) + len(body):  # the pipe was full: the rest, however it goes
                view = memoryview(header + body)[written:]
                while view:
                    view = view[os.write(self._write_fd, view) :]
        except (BrokenPipeError, ConnectionResetError) as exc:
            raise ConnectionClosed(f"peer closed the connection: {exc}") from None

    def close(self) -> None:
        if self._write_fd < 0:
            return  # closing twice could close an unrelated file that reused the number
        write_fd, self._write_fd = self._write_fd, -1
        for close in (self._reader.close, lambda: os.close(write_fd)):
            try:
                close()
            except OSError:
                pass
