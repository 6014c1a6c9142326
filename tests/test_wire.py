"""The ndarray extension round-trips every array that may travel, whatever its memory layout."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rlbench.protocol import wire

DTYPES = st.sampled_from(sorted(wire.DTYPE_CODES)).map(np.dtype)
ARRAYS = DTYPES.flatmap(
    lambda dtype: hnp.arrays(dtype, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5))
)


def round_trip(array: np.ndarray) -> np.ndarray:
    return wire.decode(wire.encode({"type": "t", "v": array}))["v"]


@settings(max_examples=300, deadline=None)
@given(ARRAYS, st.sampled_from(["as-is", "big-endian", "strided", "fortran"]))
def test_every_array_round_trips(array, layout):
    if layout == "big-endian":
        array = array.astype(array.dtype.newbyteorder(">"))
    elif layout == "strided" and array.ndim:
        array = array[..., ::2]
    elif layout == "fortran":
        array = np.asfortranarray(array)
    decoded = round_trip(array)
    assert decoded.shape == array.shape
    assert decoded.dtype == array.dtype.newbyteorder("<")
    np.testing.assert_array_equal(decoded, array)


def test_decoded_arrays_are_read_only_views():
    decoded = round_trip(np.arange(3.0))
    assert not decoded.flags.writeable
    with pytest.raises(ValueError):
        decoded[0] = 1.0


@pytest.mark.parametrize(
    "array", [np.array(["a"]), np.array([1 + 2j]), np.zeros(1, dtype="float16"), np.zeros((1,) * 33, dtype=np.int8)]
)
def test_arrays_that_cannot_travel_are_refused_at_encoding(array):
    with pytest.raises(TypeError):
        wire.encode({"type": "t", "v": array})


def test_a_cached_header_still_checks_each_payload():
    """Headers are parsed once per shape; the data length and bool bytes are checked every time."""
    payload = wire.ndarray_to_ext(np.zeros(2, dtype=bool)).data
    assert wire.ndarray_from_ext(payload).tolist() == [False, False]  # the header is now cached
    with pytest.raises(ValueError, match="wrong data length"):
        wire.ndarray_from_ext(payload + b"\0")
    with pytest.raises(ValueError, match="0 or 1"):
        wire.ndarray_from_ext(payload[:-1] + b"\2")


def test_headers_of_ever_new_shapes_cost_no_memory():
    for length in range(3 * wire.MAX_CACHED_HEADERS):
        wire.ndarray_from_ext(wire.ndarray_to_ext(np.zeros(length, dtype=np.int8)).data)
    assert len(wire._decoded_headers) <= wire.MAX_CACHED_HEADERS
    assert len(wire._encoded_headers) <= wire.MAX_CACHED_HEADERS


def test_a_frame_written_in_part_arrives_whole(monkeypatch):
    """When a write takes only part of a frame (a full pipe, a signal), the rest follows."""
    import os

    read_fd, write_fd = os.pipe()
    sender, receiver = (
        wire.StreamTransport(os.open(os.devnull, os.O_RDONLY), write_fd),
        wire.StreamTransport(read_fd, os.open(os.devnull, os.O_WRONLY)),
    )
    monkeypatch.setattr(os, "writev", lambda fd, buffers: os.write(fd, b"".join(buffers)[:3]))
    body = wire.encode({"type": "t", "v": np.arange(100)})
    sender.send(body)
    sender.close()  # a frame left unfinished would now end the stream mid-frame: TruncatedFrame
    assert receiver.recv() == body
    receiver.close()
