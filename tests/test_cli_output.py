"""./mida's filter of Blender's own lines (tools/cli_output.py): the lines captured from real runs
of this machine's Blender 5.0.1 and Mesa, and what must pass."""

import itertools
import os
import sys

from conftest import ROOT

sys.path.insert(0, os.path.join(ROOT, "tools"))
from cli_output import LineFilter  # noqa: E402

EGL = (b"EGL Error (0x3009): EGL_BAD_MATCH: Arguments are inconsistent (for example, a valid context "
       b"requires buffers not supplied by a valid surface).")
NOISE = [
    EGL,
    b"00:00.350  render           | Saved: '/proc/self/fd/3'",
    b'Info: Saved copy as ".s.blend.t7t4xfyc.part"',
    b'00:00.244  blend            | Read blend: "/tmp/h7/s.blend"',
    b"00:00.312  render           | Video append frame 12",
    # a full disk: JPEG, TIFF, EXR (its read-back), as Blender and its libraries print them
    b"Output file write error --- out of disk space?",
    b"/proc/self/fd/3: Operation not permitted",
    b"Error: Render error (Success) cannot save: '/proc/self/fd/3'",
    b'00:00.466  image.write      | ERROR OpenImageIO write failed: Could not open "/proc/self/fd/3"',
    b"/tmp/out/.x.exr.zvoyeemx.part: (EXR_ERR_BAD_CHUNK_LEADER) Invalid chunk size reconstructing chunk table",
]
KEPT = [
    b"mida_paint: wrote /tmp/h7/a.png",
    b"mida_paint: error: render failed: cannot save '/proc/self/fd/3'",     # the run's own lines, always
    b"mida_paint: 50%",
    b"00:00.388  gpu.shader       | ERROR pyGPU_Shader FragShader: ",     # a real error from Blender
    b"EGL Error (0x3003): EGL_BAD_ALLOC: out of memory",
    b"Warning: the scene has no camera",
    b"a report about x.part",
]


def filtered(lines, chunk=7):
    """The filter fed in small chunks, as a pipe delivers them."""
    data = b"".join(line + b"\n" for line in lines)
    line_filter = LineFilter()
    out = b"".join(line_filter.feed(data[i:i + chunk]) for i in range(0, len(data), chunk))
    return out + line_filter.flush()


def test_blender_noise_is_dropped_and_everything_else_kept_in_order():
    pairs = list(zip(NOISE, itertools.cycle(KEPT)))
    assert len(pairs) == len(NOISE)
    assert filtered(NOISE) == b""
    assert filtered([line for pair in pairs for line in pair]) == b"".join(kept + b"\n" for _, kept in pairs)
    for line in KEPT:
        assert filtered([line]) == line + b"\n"


def test_a_dropped_entry_takes_its_continuation_lines_along():
    lines = [b"00:00.423  image.openexr    | ERROR failed on /proc/self/fd/3:",
             b"                           |   first detail", b"                           |   second detail",
             b"mida_paint: error: cannot write x.exr: no space left on device"]
    assert filtered(lines) == lines[-1] + b"\n"
    shader = [b"00:00.388  gpu.shader       | ERROR pyGPU_Shader FragShader: ", b"                 |   651 | X"]
    assert filtered(shader) == b"".join(line + b"\n" for line in shader)


def test_a_last_line_without_newline_and_bytes_that_are_not_utf8_pass():
    line_filter = LineFilter()
    assert line_filter.feed(b"mida_paint: 10") == b""
    assert line_filter.flush() == b"mida_paint: 10"
    assert filtered([b"\xff\xfe not utf-8"]) == b"\xff\xfe not utf-8\n"
    assert filtered([EGL + b"\r"]) == b""
