"""Seeded region growing on a dense voxel array, vectorised over runs.

The candidate voxels (value in [low, high], and inside the envelope where there is one) are cut
into runs along the last axis; a breadth-first search over runs starts at the seed's run and
finds, for each run of the frontier, the overlapping runs of the neighbouring rows with two
binary searches (no edge list, no Python loop over voxels). Each run is visited once, so the
cost is the candidate mask, its runs and O(runs log runs); the number of Python steps is the
number of BFS levels (the region's extent in runs), each a handful of numpy calls.

6-connectivity: runs in the 4 face-neighbouring rows that share a column. 26-connectivity:
runs in the 8 neighbouring rows whose column intervals touch or overlap (diagonals along k).
"""

from dataclasses import dataclass

import numpy as np

CONNECTIVITIES = (6, 26)
# voxels a grow may touch: a 512 x 512 x 1024 CT; 1024^3 and beyond are refused before loading
MAX_VOXELS = 512 * 512 * 1024


class GrowError(Exception):
    """Bad input or an empty result; the message is shown to the user."""


class Cancelled(Exception):
    """Raised by a progress callback to stop a grow."""


@dataclass
class GrowResult:
    mask: np.ndarray        # bool, the volume's shape
    count: int              # voxels in the region
    box_lo: tuple           # inclusive index bounding box of the region
    box_hi: tuple
    seed: tuple             # the voxel the grow started from


def check_size(shape, limit=MAX_VOXELS):
    count = int(np.prod([int(n) for n in shape], dtype=np.int64))
    if count > limit:
        raise GrowError(f"the volume has {' x '.join(str(int(n)) for n in shape)} voxels "
                        f"({count / 1e6:.0f} M); growing is limited to {limit / 1e6:.0f} M voxels")


def _row_offsets(connectivity):
    if connectivity == 6:
        return ((0, 1), (0, -1), (1, 0), (-1, 0)), 0
    if connectivity == 26:
        return tuple((di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)), 1
    raise GrowError(f"connectivity must be 6 or 26, not {connectivity}")


def find_runs(candidate):
    """Runs of True along the last axis: (start_key, end_key, K) with key = row * K + column,
    K = columns + 1 (the padding column keeps runs of neighbouring rows apart); end exclusive.
    Both key arrays are sorted (row-major order)."""
    a, b, c = candidate.shape
    padded = np.zeros((a * b, c + 2), np.int8)
    padded[:, 1:-1] = candidate.reshape(a * b, c)
    step = np.diff(padded, axis=1)               # (rows, c + 1): +1 at a start, -1 after an end
    del padded
    flat = step.reshape(-1)
    starts = np.flatnonzero(flat == 1)
    ends = np.flatnonzero(flat == -1)
    return starts, ends, c + 1


def _expand_ranges(lo, hi):
    """Concatenated arange(lo[i], hi[i]) for all i with hi > lo."""
    counts = np.maximum(hi - lo, 0)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    keep = counts > 0
    lo, counts = lo[keep], counts[keep]
    offsets = np.cumsum(counts) - counts
    return np.arange(total, dtype=np.int64) - np.repeat(offsets - lo, counts)


def grow_runs(starts, ends, K, rows_shape, seed_run, connectivity=6, progress=None):
    """Visited flags of the runs connected to seed_run."""
    offsets, touch = _row_offsets(connectivity)
    a, b = rows_shape
    visited = np.zeros(len(starts), bool)
    visited[seed_run] = True
    frontier = np.array([seed_run], np.int64)
    found, level = 1, 0
    while len(frontier):
        row = starts[frontier] // K
        col_lo = starts[frontier] - row * K
        col_hi = ends[frontier] - row * K
        i, j = row // b, row % b
        neighbours = []
        for di, dj in offsets:
            ok = (i + di >= 0) & (i + di < a) & (j + dj >= 0) & (j + dj < b)
            if not ok.any():
                continue
            target = (row[ok] + di * b + dj) * K
            # runs of the target row overlapping [col_lo, col_hi) (touching it, with `touch`)
            first = np.searchsorted(ends, target + col_lo[ok] - touch, side="right")
            last = np.searchsorted(starts, target + col_hi[ok] + touch, side="left")
            neighbours.append(_expand_ranges(first, last))
        candidates = np.concatenate(neighbours) if neighbours else np.zeros(0, np.int64)
        candidates = np.unique(candidates[~visited[candidates]])
        visited[candidates] = True
        frontier = candidates
        found += len(candidates)
        level += 1
        if progress is not None and level % 8 == 0:
            progress(found / len(starts))
    return visited


def runs_to_mask(starts, ends, K, shape, selected):
    a, b, c = shape
    step = np.zeros(a * b * K, np.int8)
    step[starts[selected]] = 1
    step[ends[selected]] = -1
    inside = np.cumsum(step.reshape(a * b, K), axis=1, dtype=np.int8)
    return inside[:, :c].astype(bool).reshape(a, b, c)


def seed_voxel(candidate, position):
    """The voxel to start from for a continuous index position: its nearest voxel when that is a
    candidate, else the nearest candidate among the 8 voxels of the cell around it (a point picked
    on the visible surface lies between a visible and an invisible voxel); None if there is none."""
    p = np.asarray(position, np.float64)
    shape = np.array(candidate.shape)
    nearest = np.round(p).astype(int)
    if np.all(nearest >= 0) and np.all(nearest < shape) and candidate[tuple(nearest)]:
        return tuple(int(x) for x in nearest)
    base = np.floor(p).astype(int)
    corners = base + np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    inside = np.all((corners >= 0) & (corners < shape), axis=1)
    corners = corners[inside]
    corners = corners[[bool(candidate[tuple(c)]) for c in corners]]
    if len(corners) == 0:
        return None
    best = corners[np.argmin(np.linalg.norm(corners - p, axis=1))]
    return tuple(int(x) for x in best)


def grow(values, seed_position, low, high, connectivity=6, inside=None, inside_box=None, restrict=None,
         progress=None):
    """The connected region of voxels with low <= value <= high (and inside[...] where given)
    that holds the seed (a continuous index position).

    `inside` (bool, optional) restricts the region, e.g. to the envelope; `inside_box` (lo, hi,
    inclusive) is the index box outside of which `inside` is False everywhere, so only that box
    is searched (`inside` then has the box's shape). `restrict(candidate, box_lo)` instead (or as
    well) narrows the candidate voxels of the box in place (envelope_mask.restrict evaluates the
    envelope at those voxels only). `progress(fraction)` may raise Cancelled.
    Raises GrowError with a message naming what is wrong."""
    shape = values.shape
    check_size(shape)
    if not (np.isfinite(low) and np.isfinite(high)) or high < low:
        raise GrowError(f"the range {low:g} to {high:g} is empty")
    _row_offsets(connectivity)
    p = np.asarray(seed_position, np.float64)
    if not np.all(np.isfinite(p)) or np.any(p < -0.5) or np.any(p > np.array(shape) - 0.5):
        raise GrowError("the seed lies outside the volume")
    if inside_box is None:
        box_lo, box_hi = np.zeros(3, int), np.array(shape) - 1
    else:
        box_lo = np.maximum(np.asarray(inside_box[0], int), 0)
        box_hi = np.minimum(np.asarray(inside_box[1], int), np.array(shape) - 1)
    if inside is not None and not inside.any():
        raise GrowError("the envelope encloses no voxel of the volume")
    sl = tuple(slice(int(l), int(h) + 1) for l, h in zip(box_lo, box_hi))
    if progress is not None:
        progress(0.0)
    block = values[sl]
    candidate = (block >= low) & (block <= high)
    in_range = candidate
    if inside is not None:
        candidate = candidate & inside
    if restrict is not None:
        candidate = restrict(candidate.copy() if candidate is in_range else candidate, box_lo)
    restricted = inside is not None or restrict is not None
    nearest = tuple(np.clip(np.round(p).astype(int), 0, np.array(shape) - 1))
    local = seed_voxel(candidate, p - box_lo)
    if local is None:
        value = float(values[nearest])
        in_box = np.all(np.array(nearest) >= box_lo) and np.all(np.array(nearest) <= box_hi)
        if not (low <= value <= high):
            raise GrowError(f"the seed's value {value:g} lies outside the range {low:g} to {high:g}")
        if restricted and (not in_box or seed_voxel(in_range, p - box_lo) is not None):
            raise GrowError("the seed lies outside the envelope")
        raise GrowError("no voxel at the seed lies in the range")
    del in_range
    starts, ends, K = find_runs(candidate)
    del candidate
    key = (local[0] * block.shape[1] + local[1]) * K + local[2]
    seed_run = int(np.searchsorted(starts, key, side="right") - 1)
    if progress is not None:
        progress(0.1)
    visited = grow_runs(starts, ends, K, block.shape[:2], seed_run, connectivity,
                        None if progress is None else (lambda f: progress(0.1 + 0.8 * f)))
    region = runs_to_mask(starts, ends, K, block.shape, visited)
    count = int((ends[visited] - starts[visited]).sum())
    mask = np.zeros(shape, bool)
    mask[sl] = region
    occupied = [np.flatnonzero(region.any(axis=axes)) for axes in ((1, 2), (0, 2), (0, 1))]
    lo = tuple(int(box_lo[d] + occupied[d][0]) for d in range(3))
    hi = tuple(int(box_lo[d] + occupied[d][-1]) for d in range(3))
    if progress is not None:
        progress(1.0)
    seed = tuple(int(box_lo[d] + local[d]) for d in range(3))
    return GrowResult(mask, count, lo, hi, seed)
