"""Names and colours of labels: the fixed palette, and the colour tables that travel beside a
segmentation (3D Slicer's .ctbl and colour .txt, ITK-SNAP's label description file,
FreeSurfer's LUT). bpy-free.

Formats (one entry a line; '#' starts a comment; blank lines are skipped):
- Slicer (.ctbl, .txt) and FreeSurfer (FreeSurferColorLUT.txt): `VALUE NAME R G B [A]`, R G B A
  from 0 to 255. Slicer's A is the opacity (255 opaque); FreeSurfer's is a transparency
  (FreeSurfer reads alpha = 255 - A; its own LUT has A = 0 everywhere). A table whose every A
  (value 0 aside) is 0 is read as FreeSurfer's: opaque; any other as Slicer's: A / 255.
- ITK-SNAP: `VALUE R G B A VIS MSH "NAME"`, A from 0 to 1 (1 opaque), the name in quotes.
A line that is neither (garbage, a value below 0 or above MAX_VALUE, a colour out of range) is
skipped, and the table's warnings say how many and the first line's number (never its text);
where a value has two entries the later one counts, as in Slicer.
"""

import colorsys
import os
import re
from dataclasses import dataclass, field

from .importers import ScanImportError
from .importers.references import open_regular

MAX_TABLE_BYTES = 16 << 20      # FreeSurfer's full LUT is about 0.5 MB
MAX_VALUE = 1 << 24             # the largest label value a label map tells apart (labelmap.MAX_LABEL_VALUE)
NAME_LIMIT = 63                 # Blender's name length (bytes of UTF-8)

# The first six are the colours Grow Label has given its labels from the start; the rest spread
# the hue by the golden angle at two saturations, so neighbouring values differ.
_GROWN = ((0.90, 0.85, 0.70), (0.85, 0.25, 0.20), (0.25, 0.55, 0.90), (0.35, 0.80, 0.40),
          (0.95, 0.70, 0.20), (0.70, 0.40, 0.85))
PALETTE = _GROWN + tuple(
    tuple(round(c, 3) for c in colorsys.hsv_to_rgb((0.08 + 0.618034 * n) % 1.0, 0.55 + 0.25 * (n % 2),
                                                   0.92 - 0.12 * (n % 3)))
    for n in range(26))


def palette_colour(n):
    """The palette's colour for label number n (1, 2, ...): the same number always gets the
    same colour; the palette repeats after len(PALETTE) numbers."""
    return PALETTE[(int(n) - 1) % len(PALETTE)]


@dataclass
class Entry:
    name: str
    color: tuple            # r, g, b from 0 to 1
    opacity: float = 1.0


@dataclass
class ColourTable:
    path: str
    kind: str                                   # "Slicer", "FreeSurfer" or "ITK-SNAP"
    entries: dict = field(default_factory=dict)  # label value -> Entry
    warnings: list = field(default_factory=list)


# names a table beside SEG may have, tried in this order (SEG's stem: head.seg.nrrd -> head)
BESIDE_SUFFIXES = (".ctbl", ".txt", "_labels.txt", ".label", ".labels", "_LUT.txt", ".lut")


def clean_name(text, fallback):
    """A label name for Blender: printable characters only, at most NAME_LIMIT bytes, else fallback."""
    text = "".join(c for c in str(text) if c.isprintable()).strip()
    while len(text.encode("utf-8")) > NAME_LIMIT:
        text = text[:-1]
    return text.rstrip() or fallback


def table_beside(segmentation_path, stem):
    """The first colour table beside a segmentation, named after its stem; None without one."""
    folder = os.path.dirname(os.path.abspath(segmentation_path))
    for suffix in BESIDE_SUFFIXES:
        candidate = os.path.join(folder, stem + suffix)
        if os.path.isfile(candidate) and os.path.abspath(candidate) != os.path.abspath(segmentation_path):
            return candidate
    return None


_ITK_SNAP = re.compile(r'^\s*(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+([0-9.eE+-]+)\s+(\d+)\s+(\d+)\s+"(.*)"\s*$')


def _parse_line(line):
    """(kind, value, name, (r, g, b) 0..255, alpha as written) or None for garbage."""
    match = _ITK_SNAP.match(line)
    if match:
        value, r, g, b = (int(match.group(n)) for n in range(1, 5))
        alpha = float(match.group(5))
        if not 0.0 <= alpha <= 1.0:
            return None
        return "ITK-SNAP", value, match.group(8), (r, g, b), alpha
    tokens = line.split()
    if len(tokens) not in (5, 6):
        return None
    try:
        value = int(tokens[0])
        numbers = [int(t) for t in tokens[2:]]
    except ValueError:
        return None
    if len(numbers) == 4 and not 0 <= numbers[3] <= 255:
        return None
    return "Slicer", value, tokens[1], tuple(numbers[:3]), (numbers[3] if len(numbers) == 4 else None)


def read_table(path):
    """The ColourTable of a file; raises ScanImportError with one line when the file cannot be
    read as a table at all (too large, not a regular file, no entry in it)."""
    name = os.path.basename(path)
    try:
        size = os.path.getsize(path)
        if size > MAX_TABLE_BYTES:
            raise ScanImportError(f"colour table {name} is {size} bytes; a colour table is text of at most "
                                  f"{MAX_TABLE_BYTES >> 20} MiB")
        with open_regular(path) as handle:
            text = handle.read(MAX_TABLE_BYTES + 1).decode("latin-1")
    except OSError as exc:
        raise ScanImportError(f"cannot read colour table {name}: {exc.strerror or exc}") from None
    parsed, bad, kinds = {}, [], set()
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        entry = _parse_line(line)
        if entry is None or not 0 <= entry[1] <= MAX_VALUE or not all(0 <= c <= 255 for c in entry[3]):
            bad.append(number)
            continue
        kinds.add(entry[0])
        parsed[entry[1]] = entry
    if not parsed:
        raise ScanImportError(f"colour table {name} holds no label entries (lines of 'VALUE NAME R G B A', or "
                              "ITK-SNAP's 'VALUE R G B A VIS MSH \"NAME\"')")
    table = ColourTable(path, "ITK-SNAP" if kinds == {"ITK-SNAP"} else "Slicer")
    if table.kind == "Slicer":
        alphas = [e[4] for v, e in parsed.items() if v != 0 and e[0] == "Slicer" and e[4] is not None]
        if alphas and not any(alphas):
            table.kind = "FreeSurfer"
    for value, (kind, _value, text_name, rgb, alpha) in parsed.items():
        if alpha is None or table.kind == "FreeSurfer":
            opacity = 1.0
        elif kind == "ITK-SNAP":
            opacity = float(alpha)
        else:
            opacity = alpha / 255.0
        table.entries[value] = Entry(clean_name(text_name, f"Label {value}"), tuple(c / 255.0 for c in rgb), opacity)
    if bad:
        table.warnings.append(f"colour table {name}: {len(bad)} line{'s' if len(bad) > 1 else ''} "
                              f"{'are' if len(bad) > 1 else 'is'} not a label entry and "
                              f"{'were' if len(bad) > 1 else 'was'} skipped (first: line {bad[0]})")
    return table
