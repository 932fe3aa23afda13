"""The lines of Blender's and its libraries' own that `./mida` keeps off the terminal (bpy-free).

`./mida` runs the command line in a child process and forwards its stdout and stderr line by
line, dropping only the lines below: each is either harmless (Mesa's EGL_BAD_MATCH, three a
render, where the engine's GPU context is made without a surface) or about a temporary file the
run writes and then checks (safe_write stages every output under an exclusive name, written
through /proc/self/fd/N), whose outcome the run's own line reports under the file's real name.
Everything else passes through unchanged, so a real error from Blender still shows.
MIDA_CLI_VERBOSE=1 shows every line.
"""

import re

NOISE = (
    # Mesa/llvmpipe: made without a surface, the engine's offscreen context is fine
    re.compile(r"^EGL Error \(0x3009\): EGL_BAD_MATCH\b"),
    # Blender's log and reports about a staged temporary file: '/proc/self/fd/3', '.x.png.ab12cd34.part'
    re.compile(r"/proc/self/fd/\d+\b"),
    re.compile(r"\.[^/\s\"']+\.[A-Za-z0-9_]{8}\.part\b"),
    # Blender's log lines that only repeat what the run is doing
    re.compile(r"^\d+:\d+\.\d+\s+blend\s+\| Read blend: "),
    re.compile(r"^\d+:\d+\.\d+\s+render\s+\| Video append frame \d+$"),
    # libjpeg's message for a write that failed (the run says which file and why)
    re.compile(r"^Output file write error --- out of disk space\?$"),
)
OWN = "mida_paint:"        # the extension's own lines, always kept
# a continuation of Blender's multi-line log entry ("<spaces>| ...") belongs to the line before it
CONTINUATION = re.compile(r"^\s+\|")


class LineFilter:
    """Feed bytes of one stream; returns the bytes to forward, whole lines only (flush() the rest)."""

    def __init__(self):
        self._pending = b""
        self._dropping = False

    def feed(self, data):
        self._pending += data
        *lines, self._pending = self._pending.split(b"\n")
        return b"".join(line + b"\n" for line in lines if self._keep(line))

    def flush(self):
        rest, self._pending = self._pending, b""
        return rest if rest and self._keep(rest) else b""

    def _keep(self, line):
        text = line.decode("utf-8", "replace").rstrip("\r")
        if text.startswith(OWN):
            self._dropping = False
            return True
        if self._dropping and CONTINUATION.match(text):
            return False
        self._dropping = any(pattern.search(text) for pattern in NOISE)
        return not self._dropping
