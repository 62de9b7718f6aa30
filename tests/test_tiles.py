"""Tile coding and the open-addressed index table (seed 002 V-E): the same input gives the same tiles,
neighbours share tiles exactly as the offsets say, and the table finds every key it was given."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spinal.policies.tiles import EMPTY, IndexTable, ScalarTileCoder, TileCoder, TileSpec

PAPER = TileSpec(lo=(0.36, 0.0, 0.0, 0.5), hi=(0.46, 360.0, 90.0, 3.7), tiles=(10, 10, 20, 35), tilings=4)
UNIT = TileSpec(lo=(0.0, 0.0, 0.0, 0.0), hi=(10.0, 10.0, 20.0, 35.0), tiles=(10, 10, 20, 35), tilings=4)
state = st.tuples(*(st.floats(-50.0, 400.0, allow_nan=False) for _ in range(4)))


def test_the_papers_tiling_has_280000_tiles() -> None:
    assert PAPER.tiles_per_tiling == 70_000
    assert PAPER.total_tiles == 280_000


def test_offsets_are_the_asymmetric_displacements() -> None:
    """Tiling t is shifted by t·(1, 3, 5, 7)/4 of a tile width (mod 1)."""
    expected = [[0, 0, 0, 0], [0.25, 0.75, 0.25, 0.75], [0.5, 0.5, 0.5, 0.5], [0.75, 0.25, 0.75, 0.25]]
    np.testing.assert_allclose(UNIT.offsets, expected)


@settings(max_examples=200, deadline=None)
@given(state)
def test_same_input_same_tiles(x: tuple[float, ...]) -> None:
    coder = TileCoder(PAPER)
    first = coder.keys(np.array([x]))
    again = TileCoder(PAPER).keys(np.array([x]))
    assert np.array_equal(first, again)
    scalar = ScalarTileCoder(PAPER)
    assert [scalar.key(list(x), t) for t in range(4)] == first[0].tolist()
    assert len(set(first[0].tolist())) == 4  # one tile per tiling, each its own key


def test_neighbours_share_tiles_as_the_offsets_say() -> None:
    """Unit tile widths. Dimension 0 (offsets 0, 0.25, 0.5, 0.75) from 0.1 to 0.3 crosses only tiling 3's
    boundary (0.85 → 1.05); dimension 1 (offsets 0, 0.75, 0.5, 0.25) only tiling 1's; a whole width
    changes every tiling."""
    coder = TileCoder(UNIT)
    base = np.array([0.1, 0.1, 0.1, 0.1])

    def shared(a: np.ndarray, b: np.ndarray) -> list[bool]:
        ka, kb = coder.keys(a[None])[0], coder.keys(b[None])[0]
        return (ka == kb).tolist()

    assert shared(base, base + np.array([0.2, 0, 0, 0])) == [True, True, True, False]
    assert shared(base, base + np.array([0, 0.2, 0, 0])) == [True, False, True, True]
    assert shared(base, base + np.array([1.0, 0, 0, 0])) == [False] * 4
    assert shared(base, base + np.array([0.05, 0.05, 0.05, 0.05])) == [True] * 4


@settings(max_examples=200, deadline=None)
@given(state, st.integers(0, 3), st.floats(0.0, 2.0))
def test_shared_tiles_count_boundaries_crossed(x: tuple[float, ...], dim: int, step: float) -> None:
    """For any point and any move along one axis, tiling t keeps its tile iff none of t's boundaries lies
    between."""
    coder = TileCoder(UNIT)
    a = np.array(x)
    b = a.copy()
    b[dim] += step
    same = (coder.keys(a[None])[0] == coder.keys(b[None])[0]).tolist()
    off = UNIT.offsets[:, dim]
    expected = [math.floor(a[dim] + o) == math.floor(b[dim] + o) for o in off]
    assert same == expected


def test_keys_of_distinct_tiles_differ() -> None:
    coder = TileCoder(UNIT)
    grid = np.stack(np.meshgrid(*(np.arange(-3, 13) + 0.01 for _ in range(4)), indexing="ij"), -1).reshape(
        -1, 4
    )
    keys = coder.keys(grid)
    coords = coder.coordinates(grid)
    for t in range(4):
        assert len(np.unique(keys[:, t])) == len(np.unique(coords[:, t], axis=0))
    assert len(np.intersect1d(keys[:, 0], keys[:, 1])) == 0  # tilings never share a key


def test_far_outside_the_ranges_coordinates_clip() -> None:
    coder = TileCoder(UNIT)
    far = coder.coordinates(np.array([[1e9, -1e9, 0.5, 0.5]]))
    assert far[0, 0, 0] == 8191 and far[0, 0, 1] == -8191


def test_index_table_finds_what_it_inserted_and_nothing_else() -> None:
    coder = TileCoder(PAPER)
    x = np.random.default_rng(0).uniform(PAPER.lo, PAPER.hi, (250, 4))
    keys = coder.keys(x)
    table = IndexTable(12)
    slots = table.insert(keys)
    assert table.count == len(np.unique(keys))
    assert np.array_equal(table.lookup(keys), slots)
    assert np.array_equal(table.insert(keys), slots)  # inserting again claims nothing
    assert [table.find(int(k)) for k in keys[:20].ravel()] == slots[:20].ravel().tolist()
    others = coder.keys(np.random.default_rng(1).uniform(PAPER.lo, PAPER.hi, (50, 4)))
    novel = ~np.isin(others, keys)
    assert (table.lookup(others)[novel] == EMPTY).all()
    assert all(table.find(int(k)) == EMPTY for k in others[novel][:20])
    again = IndexTable(12, table.keys)  # a saved table finds the same slots
    assert np.array_equal(again.lookup(keys), slots)


def test_same_keys_in_the_same_order_give_the_same_slots() -> None:
    keys = TileCoder(PAPER).keys(np.random.default_rng(3).uniform(PAPER.lo, PAPER.hi, (100, 4)))
    a, b = IndexTable(10), IndexTable(10)
    assert np.array_equal(a.insert(keys), b.insert(keys))
    assert np.array_equal(a.keys, b.keys)


def test_a_full_table_refuses_more() -> None:
    table = IndexTable(4)  # 16 slots, 12 usable
    table.insert(np.arange(12, dtype=np.int64))
    with pytest.raises(OverflowError, match="75% full"):
        table.insert(np.array([99], dtype=np.int64))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"lo": (0.0,), "hi": (1.0, 2.0), "tiles": (1, 1)},
        {"lo": (1.0,), "hi": (1.0,), "tiles": (4,)},
        {"lo": (0.0,), "hi": (1.0,), "tiles": (0,)},
        {"lo": (0.0,) * 5, "hi": (1.0,) * 5, "tiles": (2,) * 5},
    ],
)
def test_bad_specs_are_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        TileSpec(**kwargs)
