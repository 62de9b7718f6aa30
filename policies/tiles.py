"""Tile coding with an open-addressed index table: the linear function approximator of seed 002 IV-B, V-E.

A state x in D continuous dimensions is covered by T axis-parallel tilings. Tiling t is the grid of
width w_j = (hi_j − lo_j) / n_j in each dimension j, shifted by t·d_j/T of a width, where d = (1, 3, 5,
7, …) is the asymmetric displacement Sutton & Barto recommend (9.5.4), so no two tilings move together.
The tilings are unbounded ("infinite", as the paper says) up to ±8191 widths, where the packed key
runs out of bits and coordinates are clipped. A tile's key packs (t, c_1 … c_D) exactly into 64 bits;
the index table maps each key seen to a slot by Fibonacci hashing with linear probing (open
addressing, as the paper stores its parameters and traces). The slot is the feature's index in every
weight array, so the table is saved with the weights. numpy has no hash table, hence this one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

COORD_BITS = 14  # per dimension: coordinates in ±8191 tile widths
COORD_LIMIT = (1 << (COORD_BITS - 1)) - 1
TILING_BITS = 7
EMPTY = -1
_GOLDEN = 0x9E3779B97F4A7C15  # 2⁶⁴/φ: Fibonacci hashing (Knuth, TAOCP 6.4)
_MASK64 = (1 << 64) - 1


@dataclass(frozen=True)
class TileSpec:
    """Ranges and tile counts per dimension, and the number of offset tilings."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    tiles: tuple[int, ...]
    tilings: int = 4

    def __post_init__(self) -> None:
        d = len(self.tiles)
        if not (len(self.lo) == len(self.hi) == d) or d == 0:
            raise ValueError(f"lo {self.lo}, hi {self.hi} and tiles {self.tiles} must have one entry a dim")
        if d * COORD_BITS + TILING_BITS > 63:
            raise ValueError(f"{d} dimensions do not pack into a 63-bit key")
        if not all(h > lo for lo, h in zip(self.lo, self.hi, strict=True)):
            raise ValueError(f"every hi must exceed its lo: {self.lo} .. {self.hi}")
        if any(n < 1 for n in self.tiles) or not 1 <= self.tilings < (1 << TILING_BITS):
            raise ValueError(f"tiles {self.tiles} must be >= 1, tilings 1..{(1 << TILING_BITS) - 1}")

    @property
    def dims(self) -> int:
        return len(self.tiles)

    @property
    def width(self) -> np.ndarray:
        return (np.asarray(self.hi) - np.asarray(self.lo)) / np.asarray(self.tiles)

    @property
    def offsets(self) -> np.ndarray:
        """(T, D): how far tiling t's grid is shifted, in tile widths: t·d_j/T with d = 1, 3, 5, …"""
        displacement = 2 * np.arange(self.dims) + 1
        return (np.arange(self.tilings)[:, None] * displacement[None, :] / self.tilings) % 1.0

    @property
    def tiles_per_tiling(self) -> int:
        return int(np.prod(self.tiles))

    @property
    def total_tiles(self) -> int:
        """The paper's count: tiles per tiling times tilings (10·10·20·35·4 = 280,000)."""
        return self.tiles_per_tiling * self.tilings


class TileCoder:
    """State → the T tile keys that contain it; pure, so the same input always gives the same keys."""

    def __init__(self, spec: TileSpec) -> None:
        self.spec = spec
        self._lo = np.asarray(spec.lo, dtype=np.float64)
        self._inv_width = 1.0 / spec.width
        self._offsets = spec.offsets
        self._shifts = np.array([COORD_BITS * (spec.dims - 1 - j) for j in range(spec.dims)], dtype=np.int64)
        self._tiling_key = np.arange(spec.tilings, dtype=np.int64) << (COORD_BITS * spec.dims)

    def coordinates(self, x: np.ndarray) -> np.ndarray:
        """(N, T, D) integer tile coordinates of N states (clipped to ±8191 widths)."""
        u = (np.atleast_2d(np.asarray(x, dtype=np.float64)) - self._lo) * self._inv_width
        c = np.floor(u[:, None, :] + self._offsets[None, :, :])
        return np.clip(c, -COORD_LIMIT, COORD_LIMIT).astype(np.int64)

    def keys(self, x: np.ndarray) -> np.ndarray:
        """(N, T) packed keys: tiling index, then each coordinate biased to be non-negative."""
        c = self.coordinates(x) + COORD_LIMIT
        return (c << self._shifts).sum(axis=2) | self._tiling_key


class ScalarTileCoder:
    """The same keys as `TileCoder.keys` for one state, in plain float and int arithmetic (no numpy
    allocation), for an executor that runs inside the loop."""

    def __init__(self, spec: TileSpec) -> None:
        self.tilings = spec.tilings
        self._lo = [float(v) for v in spec.lo]
        self._inv_width = [float(v) for v in 1.0 / spec.width]
        self._offsets = [[float(v) for v in row] for row in spec.offsets]
        self._shifts = [COORD_BITS * (spec.dims - 1 - j) for j in range(spec.dims)]
        self._tiling_key = [t << (COORD_BITS * spec.dims) for t in range(spec.tilings)]

    def key(self, x: list[float], t: int) -> int:
        """Tiling t's key of state x."""
        key = self._tiling_key[t]
        offsets = self._offsets[t]
        for j, shift in enumerate(self._shifts):
            c = math.floor((x[j] - self._lo[j]) * self._inv_width[j] + offsets[j])
            c = min(max(c, -COORD_LIMIT), COORD_LIMIT)
            key |= (c + COORD_LIMIT) << shift
        return key


def fibonacci_slot(keys: np.ndarray, bits: int) -> np.ndarray:
    """Home slots of keys in a table of 2**bits: the top bits of key × 2⁶⁴/φ (mod 2⁶⁴)."""
    with np.errstate(over="ignore"):
        mixed = keys.astype(np.uint64) * np.uint64(_GOLDEN)
    return (mixed >> np.uint64(64 - bits)).astype(np.int64)


class IndexTable:
    """Open-addressed table (linear probing) from tile key to slot; `keys[slot]` is EMPTY when free."""

    def __init__(self, bits: int = 12, keys: np.ndarray | None = None) -> None:
        if not 4 <= bits <= 30:
            raise ValueError(f"table of 2**{bits} slots: bits must be 4..30")
        self.bits = bits
        self.capacity = 1 << bits
        self._mask = self.capacity - 1
        if keys is None:
            self.keys = np.full(self.capacity, EMPTY, dtype=np.int64)
        else:
            if keys.shape != (self.capacity,) or keys.dtype != np.int64:
                raise ValueError(f"saved keys {keys.shape} {keys.dtype} do not fit 2**{bits} int64 slots")
            self.keys = keys.copy()
        self.count = int((self.keys != EMPTY).sum())

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """Slots of these keys, EMPTY for keys never inserted (vectorised probing, at most capacity steps)."""
        flat = np.asarray(keys, dtype=np.int64).ravel()
        slot = fibonacci_slot(flat, self.bits)
        out = np.full(flat.shape, EMPTY, dtype=np.int64)
        pending = np.arange(flat.size)
        for _ in range(self.capacity):
            if pending.size == 0:
                break
            seen = self.keys[slot[pending]]
            hit = seen == flat[pending]
            out[pending[hit]] = slot[pending[hit]]
            more = ~hit & (seen != EMPTY)
            pending = pending[more]
            slot[pending] = (slot[pending] + 1) & self._mask
        return out.reshape(np.shape(keys))

    def insert(self, keys: np.ndarray) -> np.ndarray:
        """Slots of these keys, claiming free slots for new ones (in the order given: deterministic)."""
        slots = self.lookup(keys)
        flat_keys, flat_slots = np.asarray(keys, dtype=np.int64).ravel(), slots.ravel()
        for i in np.flatnonzero(flat_slots == EMPTY):
            flat_slots[i] = self._claim(int(flat_keys[i]))
        return flat_slots.reshape(slots.shape)

    def _claim(self, key: int) -> int:
        if self.count >= self.capacity * 3 // 4:
            raise OverflowError(f"index table of {self.capacity} slots is 75% full; use more bits")
        slot = int(fibonacci_slot(np.array([key]), self.bits)[0])
        while self.keys[slot] not in (EMPTY, key):
            slot = (slot + 1) & self._mask
        if self.keys[slot] == EMPTY:
            self.keys[slot] = key
            self.count += 1
        return slot

    def find(self, key: int) -> int:
        """One key's slot (EMPTY if absent) in scalar integer arithmetic: no numpy allocation (the loop)."""
        slot = ((key * _GOLDEN) & _MASK64) >> (64 - self.bits)
        keys = self.keys
        for _ in range(self.capacity):
            seen = int(keys[slot])
            if seen == key:
                return slot
            if seen == EMPTY:
                return EMPTY
            slot = (slot + 1) & self._mask
        return EMPTY
