"""A volume's labels as one label map for drawing them in their colours (modes/labels.py): the label
number of each voxel (the label's place in the volume's label list, 1..LABEL_COUNT; 0 none), the
colour and opacity of each number, and the macro cells near a shown label. bpy-free.

Grown labels (mask files) and the labels of imported maps join one map in list order: where labels
overlap, the later one's number is kept. The numbers stay while labels are shown, hidden or recoloured
(those change the table alone, LABEL_COUNT + 1 texels); the files are read again only when they
change."""

from dataclasses import dataclass

import numpy as np

from ..constants import LABEL_COUNT
from ..volume import macro
from . import label_io


@dataclass(frozen=True)
class LabelEntry:
    """One label of the volume's list as the frame draws it."""
    file: str                  # label_io.LabelFile: its file, and its number in the file (0 a mask)
    color: tuple               # linear RGB
    opacity: float
    show: bool


def read_numbers(openvdb, entries, shape, index_to_object):
    """uint8 label map (shape) of the entries' files: entry n (from 0) gives number n + 1 where its
    label is set, later entries over earlier ones; each file read once. At most LABEL_COUNT entries
    (later ones are left out: numbers_note says so). Raises vdb.VolumeLoadError."""
    numbers = np.zeros(tuple(shape), np.uint8)
    by_file = {}
    for number, entry in enumerate(entries[:LABEL_COUNT], 1):
        by_file.setdefault(str(entry.file), []).append((number, getattr(entry.file, "value", 0)))
    written = []                  # (number, region slices, its voxels) in list order, after every read
    for path, labels in by_file.items():
        masks = [(n, v) for n, v in labels if v == 0]
        values = [(n, v) for n, v in labels if v != 0]
        if masks:
            placed = label_io.read_placed(openvdb, path, shape, index_to_object, label_io.GRID_NAME)
            if placed is not None:
                written += [(n, placed[0], placed[1] > 0.5) for n, _ in masks]
        if values:
            placed = label_io.read_placed(openvdb, path, shape, index_to_object, label_io.MAP_GRID_NAME)
            if placed is not None:
                written += [(n, placed[0], placed[1] == v) for n, v in values]
    for number, region, held in sorted(written, key=lambda w: w[0]):
        numbers[region][held] = number
    return numbers


def numbers_note(entries):
    """A line where the list holds more labels than a map draws, else ''."""
    if len(entries) <= LABEL_COUNT:
        return ""
    return f"{len(entries) - LABEL_COUNT} labels after the first {LABEL_COUNT} are not drawn in their colours"


def colour_table(entries):
    """(LABEL_COUNT + 1, 4) float32: row n the colour and opacity of entry n - 1, opacity 0 where it is
    hidden; row 0 (no label) and the rows of no entry zero."""
    table = np.zeros((LABEL_COUNT + 1, 4), np.float32)
    for number, entry in enumerate(entries[:LABEL_COUNT], 1):
        if entry.show:
            table[number] = (*entry.color[:3], entry.opacity)
    return table


def uniform_cells(numbers, cell_size):
    """float32 macro cells (volume/macro.py, its apron included): the label number every voxel a sample
    of the cell reads holds, where they all hold one (0 for none), else -1. Every sample in such a cell
    picks that number (shown) or none: a ray already in that label can skip the cell
    (gpu_shaders/modes/labels.glsl labels_idle)."""
    mm = macro.min_max_cells(np.asarray(numbers, np.uint8), cell_size)
    return np.where(mm[..., 0] == mm[..., 1], mm[..., 0], -1.0).astype(np.float32)


def shown_cells(numbers, table, cell_size):
    """Bool macro cells (volume/macro.py, its apron included: the voxels a sample of the cell reads)
    holding a voxel of a shown label (opacity > 0): the cells the label colours can draw in."""
    shown = np.asarray(table)[:, 3] > 0.0
    return macro.min_max_cells(shown[numbers], cell_size)[..., 1] > 0
