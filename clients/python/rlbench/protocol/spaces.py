"""Spaces of protocol v1 (SPEC.md, "Spaces and batches"): what an action, state or observation takes.

On the wire every value travels in a batch of N values:

| space                 | one value                 | a batch of N                               |
|-----------------------|---------------------------|--------------------------------------------|
| Discrete(n, start)    | an int                    | int64 array (N,)                           |
| Box(low, high)        | an array of low's shape   | array (N, *shape) in low's dtype           |
| MultiDiscrete(nvec)   | an int64 vector (k,)      | int64 array (N, k)                         |
| MultiBinary(n)        | an int8 vector of bits    | int8 array (N, n)                          |
| Dict(spaces)          | a dict name -> value      | a map name -> batch of that sub-space      |
| Tuple(spaces)         | a tuple of values         | a list of batches, one per sub-space       |

`validate_batch` is the one gate every incoming batch passes through on the server;
`stack` builds a batch from values, `items` splits one into values, `item(batch, i)` takes one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from rlbench.protocol.errors import InvalidArgument, OutOfRange

Batch: TypeAlias = Any
"""A batch of a space's values: an ndarray, a dict of batches (Dict) or a list of batches (Tuple).
Which one depends on the space, so callers holding any `Space` see this alias."""


class _ArraySpace:
    """Shared behaviour of the spaces whose batches are one ndarray."""

    @property
    def shape(self) -> tuple[int, ...]:
        """The shape of one value."""
        raise NotImplementedError

    @property
    def dtype(self) -> np.dtype:
        raise NotImplementedError

    def stack(self, values) -> np.ndarray:
        if len(values) == 1:  # one instance, the common case: no list for numpy to walk
            return np.array(values[0], dtype=self.dtype).reshape((1, *self.shape))
        return np.asarray(values, dtype=self.dtype).reshape((-1, *self.shape))

    def as_batch(self, batch) -> np.ndarray:
        """A caller's batch in its wire form, dtype kept so the server can still refuse bad values."""
        return np.asarray(batch)

    def item(self, batch: Batch, index: int):
        return batch[index]

    def take(self, batch: Batch, index) -> np.ndarray:
        """The sub-batch at `index` (an integer array or a boolean mask)."""
        return batch[index]

    def put(self, batch: Batch, index, values: Batch) -> None:
        """Overwrite the items of `batch` at `index` with the batch `values`, in place."""
        batch[index] = values

    def items(self, batch: Batch) -> list:
        """Per-item values the caller may change: writable copies of the rows."""
        return [np.array(batch[0])] if len(batch) == 1 else list(np.array(batch))


@dataclass(frozen=True)
class Discrete(_ArraySpace):
    """The integers start, start+1, ..., start+n-1 (start is 0 unless given)."""

    n: int
    start: int = 0

    shape = ()
    dtype = np.dtype(np.int64)

    def __post_init__(self):
        if self.n < 1:
            raise ValueError("a Discrete space needs n >= 1")

    def to_wire(self) -> dict:
        return {"kind": "discrete", "n": self.n, **({"start": self.start} if self.start else {})}

    def validate_batch(self, values, name: str, size: int | None = None) -> np.ndarray:
        array = _integer_batch(values, name, (), size)
        lowest, highest = _extremes(array)
        if array.size and (lowest < self.start or highest >= self.start + self.n):
            raise OutOfRange(f"{name}: values must lie in [{self.start}, {self.start + self.n - 1}]")
        return array.astype(np.int64, copy=False)

    def item(self, batch: Batch, index: int) -> int:
        return int(batch[index])

    def items(self, batch: Batch) -> list[int]:
        return batch.tolist()

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """A batch of `count` uniform draws."""
        return self.start + rng.integers(self.n, size=count)


@dataclass(frozen=True, eq=False)
class Box(_ArraySpace):
    """Real (or integer) arrays of a fixed shape with elementwise bounds low <= x <= high."""

    low: np.ndarray
    high: np.ndarray

    def __post_init__(self):
        low = np.asarray(self.low)
        high = np.broadcast_to(np.asarray(self.high, dtype=low.dtype), low.shape)
        if np.any(low > high):
            raise ValueError("a Box needs low <= high")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", np.array(high))

    @property
    def shape(self) -> tuple[int, ...]:
        return self.low.shape

    @property
    def dtype(self) -> np.dtype:
        return self.low.dtype

    def __eq__(self, other):
        return (
            isinstance(other, Box)
            and self.dtype == other.dtype
            and np.array_equal(self.low, other.low)
            and np.array_equal(self.high, other.high)
        )

    def to_wire(self) -> dict:
        return {"kind": "box", "low": self.low, "high": self.high}

    def validate_batch(self, values, name: str, size: int | None = None) -> np.ndarray:
        array = _as_array(values, name)
        if array.dtype.kind not in "iuf":
            raise InvalidArgument(f"{name}: expected numbers, got dtype {array.dtype}")
        _check_shape(array, self.shape, name, size)
        if self.dtype.kind in "iu" and array.dtype.kind == "f" and not np.all(np.mod(array, 1) == 0):
            raise InvalidArgument(f"{name}: this Box holds integers, got fractions")
        # Compare before converting, so that out-of-range integers cannot wrap into range.
        if not np.all((array >= self.low) & (array <= self.high)):
            raise OutOfRange(f"{name}: values must lie within the Box bounds (NaN never does)")
        return array.astype(self.dtype, copy=False)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """A batch of `count` uniform draws; unbounded sides are replaced by +-1 around the bound."""
        low = np.where(np.isfinite(self.low), self.low, np.where(np.isfinite(self.high), self.high - 1.0, -1.0))
        high = np.where(np.isfinite(self.high), self.high, low + 2.0)
        if self.dtype.kind in "iu":
            return rng.integers(low, high, size=(count, *self.shape), endpoint=True).astype(self.dtype)
        return rng.uniform(low, high, size=(count, *self.shape)).astype(self.dtype)


@dataclass(frozen=True, eq=False)
class MultiDiscrete(_ArraySpace):
    """Integer vectors x with start[i] <= x[i] < start[i] + nvec[i]: a factored state, a joint action."""

    nvec: np.ndarray
    start: np.ndarray | None = None
    """Each element's smallest value; None means zeros (`__post_init__` then stores the zeros)."""

    dtype = np.dtype(np.int64)

    def __post_init__(self):
        nvec = np.asarray(self.nvec, dtype=np.int64).reshape(-1)
        if np.any(nvec < 1):
            raise ValueError("a MultiDiscrete space needs every nvec[i] >= 1")
        start = np.zeros_like(nvec) if self.start is None else np.asarray(self.start, dtype=np.int64).reshape(-1)
        if start.shape != nvec.shape:
            raise ValueError("MultiDiscrete start must have the shape of nvec")
        object.__setattr__(self, "nvec", nvec)
        object.__setattr__(self, "start", start)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.nvec.shape

    @property
    def lows(self) -> np.ndarray:
        """`start` as stored: an array, never None."""
        return np.zeros_like(self.nvec) if self.start is None else self.start

    def __eq__(self, other):
        return (
            isinstance(other, MultiDiscrete)
            and np.array_equal(self.nvec, other.nvec)
            and np.array_equal(self.lows, other.lows)
        )

    def to_wire(self) -> dict:
        return {"kind": "multi_discrete", "nvec": self.nvec, **({"start": self.lows} if self.lows.any() else {})}

    def validate_batch(self, values, name: str, size: int | None = None) -> np.ndarray:
        array = _integer_batch(values, name, self.shape, size)
        if array.size and (np.any(array < self.lows) or np.any(array >= self.lows + self.nvec)):
            raise OutOfRange(f"{name}: element i of each value must lie in [start[i], start[i] + nvec[i])")
        return array.astype(np.int64, copy=False)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """A batch of `count` uniform draws."""
        return self.lows + rng.integers(self.nvec, size=(count, *self.shape))


@dataclass(frozen=True)
class MultiBinary(_ArraySpace):
    """Vectors of n bits, each 0 or 1, travelling as int8."""

    n: int

    dtype = np.dtype(np.int8)

    def __post_init__(self):
        if self.n < 1:
            raise ValueError("a MultiBinary space needs n >= 1")

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.n,)

    def to_wire(self) -> dict:
        return {"kind": "multi_binary", "n": self.n}

    def validate_batch(self, values, name: str, size: int | None = None) -> np.ndarray:
        array = _as_array(values, name)
        if array.size and array.dtype.kind not in "iub":
            raise InvalidArgument(f"{name}: expected bits, got dtype {array.dtype}")
        _check_shape(array, self.shape, name, size)
        lowest, highest = _extremes(array)
        if array.size and (lowest < 0 or highest > 1):
            raise OutOfRange(f"{name}: every element must be 0 or 1")
        return array.astype(np.int8, copy=False)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """A batch of `count` uniform draws."""
        return rng.integers(2, size=(count, self.n)).astype(np.int8)


@dataclass(frozen=True)
class Dict:
    """Named sub-spaces; a value is a dict with one value per name, in the declared order."""

    spaces: dict

    def to_wire(self) -> dict:
        return {"kind": "dict", "spaces": {name: space.to_wire() for name, space in self.spaces.items()}}

    def validate_batch(self, values, name: str, size: int | None = None) -> dict:
        if not isinstance(values, dict) or list(values) != list(self.spaces):
            raise InvalidArgument(f"{name}: expected a map with the keys {list(self.spaces)}, in that order")
        batches = {key: space.validate_batch(values[key], f"{name}.{key}", size) for key, space in self.spaces.items()}
        _check_equal_sizes(batches.values(), name)
        return batches

    def stack(self, values) -> dict:
        return {key: space.stack([value[key] for value in values]) for key, space in self.spaces.items()}

    def as_batch(self, batch: dict) -> dict:
        return {key: space.as_batch(batch[key]) for key, space in self.spaces.items()}

    def item(self, batch: Batch, index: int) -> dict:
        return {key: space.item(batch[key], index) for key, space in self.spaces.items()}

    def take(self, batch: Batch, index) -> dict:
        return {key: space.take(batch[key], index) for key, space in self.spaces.items()}

    def put(self, batch: Batch, index, values: Batch) -> None:
        for key, space in self.spaces.items():
            space.put(batch[key], index, values[key])

    def items(self, batch: Batch) -> list[dict]:
        columns = {key: space.items(batch[key]) for key, space in self.spaces.items()}
        return [dict(zip(columns, row)) for row in zip(*columns.values())]

    def sample(self, rng: np.random.Generator, count: int) -> dict:
        return {key: space.sample(rng, count) for key, space in self.spaces.items()}


@dataclass(frozen=True)
class Tuple:
    """Positional sub-spaces; a value is a tuple with one value per sub-space."""

    spaces: tuple

    def to_wire(self) -> dict:
        return {"kind": "tuple", "spaces": [space.to_wire() for space in self.spaces]}

    def validate_batch(self, values, name: str, size: int | None = None) -> list:
        if not isinstance(values, list) or len(values) != len(self.spaces):
            raise InvalidArgument(f"{name}: expected a list of {len(self.spaces)} batches, one per sub-space")
        batches = [
            space.validate_batch(value, f"{name}[{k}]", size)
            for k, (space, value) in enumerate(zip(self.spaces, values))
        ]
        _check_equal_sizes(batches, name)
        return batches

    def stack(self, values) -> list:
        return [space.stack([value[k] for value in values]) for k, space in enumerate(self.spaces)]

    def as_batch(self, batch: list) -> list:
        return [space.as_batch(column) for space, column in zip(self.spaces, batch)]

    def item(self, batch: Batch, index: int) -> tuple:
        return tuple(space.item(column, index) for space, column in zip(self.spaces, batch))

    def take(self, batch: Batch, index) -> list:
        return [space.take(column, index) for space, column in zip(self.spaces, batch)]

    def put(self, batch: Batch, index, values: Batch) -> None:
        for space, column, new in zip(self.spaces, batch, values):
            space.put(column, index, new)

    def items(self, batch: Batch) -> list[tuple]:
        return list(zip(*(space.items(column) for space, column in zip(self.spaces, batch))))

    def sample(self, rng: np.random.Generator, count: int) -> list:
        return [space.sample(rng, count) for space in self.spaces]


Space = Discrete | Box | MultiDiscrete | MultiBinary | Dict | Tuple


def batch_size(space: Space, batch) -> int:
    """N, the number of values in a validated batch."""
    if isinstance(space, Dict):
        return batch_size(next(iter(space.spaces.values())), next(iter(batch.values()))) if space.spaces else 0
    if isinstance(space, Tuple):
        return batch_size(space.spaces[0], batch[0]) if space.spaces else 0
    return len(batch)


def space_from_wire(description) -> Space:
    """Rebuild a space from its handshake description."""
    if not isinstance(description, dict):
        raise InvalidArgument("a space description must be a map")
    kind = description.get("kind")
    if kind == "discrete":
        return Discrete(int(description["n"]), int(description.get("start", 0)))
    if kind == "box":
        return Box(np.asarray(description["low"]), np.asarray(description["high"]))
    if kind == "multi_discrete":
        return MultiDiscrete(np.asarray(description["nvec"]), description.get("start"))
    if kind == "multi_binary":
        return MultiBinary(int(description["n"]))
    if kind == "dict":
        return Dict({name: space_from_wire(sub) for name, sub in description["spaces"].items()})
    if kind == "tuple":
        return Tuple(tuple(space_from_wire(sub) for sub in description["spaces"]))
    raise InvalidArgument(f"unknown space kind {kind!r}")


def _integer_batch(values, name: str, item_shape: tuple, size: int | None) -> np.ndarray:
    array = _as_array(values, name)
    if array.size and array.dtype.kind not in "iu":
        raise InvalidArgument(f"{name}: expected integers, got dtype {array.dtype}")
    _check_shape(array, item_shape, name, size)
    return array


def _extremes(array: np.ndarray) -> tuple:
    """The smallest and largest element (0, 0 when empty); one element is read without numpy's reductions."""
    if array.size == 1:
        value = array.item()
        return value, value
    return (array.min(), array.max()) if array.size else (0, 0)


def _check_equal_sizes(batches, name: str) -> None:
    sizes = {len(batch) for batch in batches if isinstance(batch, np.ndarray)}
    if len(sizes) > 1:
        raise InvalidArgument(f"{name}: every sub-space needs the same number of values, got {sorted(sizes)}")


def _as_array(values, name: str) -> np.ndarray:
    if isinstance(values, np.ndarray):
        return values
    if isinstance(values, list) and _numbers_only(values):
        try:
            return np.asarray(values)
        except (ValueError, OverflowError):  # ragged nesting, or integers beyond 64 bits
            pass
    raise InvalidArgument(f"{name}: expected an ndarray (ext type 1) or (nested) lists of numbers")


def _numbers_only(values: list) -> bool:
    """True if every leaf of the nested lists is an int or a float (bool is not a number here)."""
    pending = [values]
    while pending:  # iterative: msgpack allows nesting deeper than Python's recursion limit
        for value in pending.pop():
            if isinstance(value, list):
                pending.append(value)
            elif type(value) not in (int, float):
                return False
    return True


def _check_shape(array: np.ndarray, item_shape: tuple, name: str, size: int | None) -> None:
    if array.ndim != 1 + len(item_shape) or array.shape[1:] != item_shape:
        raise InvalidArgument(f"{name}: expected shape {('N', *item_shape)}, got {array.shape}")
    if size is not None and array.shape[0] != size:
        raise InvalidArgument(f"{name}: expected {size} values, got {array.shape[0]}")
