"""Bounded top-down grids: the one size rule every x-y grid of lzbench follows (issue 13, item 5).

A grid over the bounding box of the points is only as small as the points are close together: one
point 50 km from a 200 m tile makes a 1 m grid of 10^7 cells or more. So every grid is checked
before it is allocated:

* **Cell coordinates fit 31 bits per axis** (`check_span`): a span of more than 2^31 cells on either
  axis is a `DataError` naming the span. Below that, integer cell coordinates, their differences and
  the flat key ``iy * nx + ix`` all fit int64 exactly, so no cast or key can wrap around silently
  (NumPy's float-to-int cast of an out-of-range value is undefined, and int64 products overflow
  without an error).
* **A dense grid holds at most `dense_cell_limit(N)` cells** = max(CELLS_PER_POINT * N, FIXED_CELLS):
  O(N) plus a fixed cap, whatever the extent. Above it, a grid numbers only its occupied cells
  (`np.unique`, O(N): prelabel, the Scherer statistics, LAS tiling), splits the cloud at empty strips
  (LAS height above ground), or raises `GridTooLarge` (landing-site grids), which says how large the
  grid would be and what to do.

The limit changes no result where it used to switch formulations: the dense and the sparse
formulations of prelabel and Scherer give the same values (both number the occupied cells in key
order), and their old switch point (max(4 N, 2^20) cells) is below this one. The height-above-ground
grid and the landing-site grid had no limit: every input under it is computed exactly as before.
"""

from __future__ import annotations

import math
from pathlib import Path

from lzbench.errors import DataError

# 2^31 cells per axis: the largest span whose cell coordinates (and iy * nx + ix) fit int64 exactly.
MAX_AXIS_CELLS = 1 << 31
# A dense grid may hold this many cells per point ...
CELLS_PER_POINT = 4
# ... or this many whatever the point count: 2 Mi cells (1.4 x 1.4 km at 1 m, 0.7 x 0.7 km at 0.5 m),
# 16 MiB per float64 layer; the landing-site grid, the heaviest (~220 bytes a cell), stays under 0.5 GiB.
FIXED_CELLS = 1 << 21


class GridTooLarge(DataError):
    """A dense grid over the points' bounding box would exceed `dense_cell_limit` (far outliers)."""


def dense_cell_limit(n_points: int) -> int:
    """The most cells a dense grid over `n_points` points may hold: O(N) plus a fixed cap."""
    return max(CELLS_PER_POINT * int(n_points), FIXED_CELLS)


def check_span(
    lo: float, hi: float, cell: float, axis: str, source: str | Path | None = None, what: str = "grid"
) -> None:
    """Raise DataError when [lo, hi] spans MAX_AXIS_CELLS cells of `cell` metres or more.

    The test is done in floating point, before any cast to integers, so it also catches spans
    whose cell coordinates would not fit int64 at all.
    """
    span = float(hi) - float(lo)
    if not (math.isfinite(span) and span / float(cell) < MAX_AXIS_CELLS):
        raise DataError(
            source,
            f"the points span {span:.6g} m in {axis}: over 2^31 cells of {cell:g} m for the {what}; "
            "far outliers or wrong coordinates? (remove them or crop the cloud)",
        )


def check_dense(
    shape: tuple[int, ...],
    n_points: int,
    cell: float,
    source: str | Path | None = None,
    what: str = "grid",
    hint: str = "remove far outliers or crop the cloud",
) -> None:
    """Raise `GridTooLarge` when a dense grid of `shape` cells exceeds `dense_cell_limit(n_points)`."""
    cells = math.prod(int(s) for s in shape)
    limit = dense_cell_limit(n_points)
    if cells > limit:
        dims = " x ".join(f"{int(s) * cell:.6g}" for s in reversed(shape))
        raise GridTooLarge(
            source,
            f"the points span {dims} m: a {cell:g} m {what} would hold {cells:,} cells, over the limit of "
            f"{limit:,} for {n_points:,} points (far outliers?); {hint}",
        )
