"""Runs the add-on's command line through the bpy module (used by ./mida).

As a script it runs the command line in a child process and keeps Blender's own noise off the
terminal (run_filtered, tools/cli_output.py); MIDA_CLI_VERBOSE=1 runs it here and shows every line."""

import atexit
import importlib.util
import os
import shutil
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_addon():
    """Import the repository as the package mida_paint. Its register() is undone at exit,
    before the bpy module's own exit handler (atexit runs last-in first-out), so the add-on's
    GPU objects are freed before Blender checks for leaks ("Not freed memory blocks")."""
    spec = importlib.util.spec_from_file_location(
        "mida_paint", os.path.join(ROOT, "__init__.py"), submodule_search_locations=[ROOT])
    module = importlib.util.module_from_spec(spec)
    sys.modules["mida_paint"] = module
    spec.loader.exec_module(module)
    atexit.register(_unregister_at_exit, module)
    return module


def _unregister_at_exit(module):
    try:
        if getattr(module, "_modules", None):
            module.unregister()
            module._modules = None
    except Exception:   # exiting anyway; an add-on already unregistered by the script
        pass


def remove_session_tempdir():
    """Blender removes its per-session temporary folder (blender_XXXXXX) at a normal exit;
    os._exit skips that, so remove it here (only a folder of that name)."""
    import bpy
    tempdir = os.path.normpath(bpy.app.tempdir or "")
    if os.path.basename(tempdir).startswith("blender_") and os.path.isdir(tempdir):
        shutil.rmtree(tempdir, ignore_errors=True)


def run_child(argv):
    """The command line itself, in this process; never returns."""
    import bpy  # noqa: F401  (Blender as a Python module)
    addon = load_addon()
    addon.register()
    from mida_paint.operators import cli
    code = cli.main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    _flush_c_streams()
    remove_session_tempdir()
    os._exit(code)   # skip bpy's slow and noisy interpreter teardown


def _flush_c_streams():
    """os._exit skips C's stdio flush: what Blender printed with printf would be lost in a pipe."""
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


CHILD = "MIDA_CLI_CHILD"
VERBOSE = "MIDA_CLI_VERBOSE"


def run_filtered(argv):
    """run_child in a child process whose stdout and stderr are forwarded line by line without
    the lines of Blender's own that tools/cli_output.py names. The child has a process group of
    its own, so a Ctrl-C reaches it once, forwarded from here like SIGTERM and SIGHUP (each is
    an interrupt there: nothing is left behind), and it gets SIGTERM if this process dies.
    Returns the child's exit code (128 + N for a child killed by signal N)."""
    import selectors
    import signal
    import subprocess
    from cli_output import LineFilter

    die_with_parent = _death_signal(signal.SIGTERM)
    child = subprocess.Popen([sys.executable, os.path.abspath(__file__), *argv],
                             env=dict(os.environ, **{CHILD: "1", "PYTHONUNBUFFERED": "1"}),
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             process_group=0, preexec_fn=die_with_parent)
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, lambda number, _frame: child.send_signal(number))
    selector = selectors.DefaultSelector()
    for pipe, target in ((child.stdout, sys.stdout.buffer), (child.stderr, sys.stderr.buffer)):
        selector.register(pipe, selectors.EVENT_READ, (LineFilter(), target))
    broken = set()
    while selector.get_map():
        for key, _events in selector.select():
            line_filter, target = key.data
            data = os.read(key.fd, 1 << 16)
            if not data:
                selector.unregister(key.fileobj)
            chunk = line_filter.feed(data) if data else line_filter.flush()
            if chunk and target not in broken:
                try:
                    target.write(chunk)
                    target.flush()
                except BrokenPipeError:     # `./mida ... | head`: keep draining, stop writing
                    broken.add(target)
    code = child.wait()
    return 128 - code if code < 0 else code


def _death_signal(signum):
    """A preexec_fn asking Linux to send signum to the child when this process dies (prctl
    PR_SET_PDEATHSIG); a no-op elsewhere."""
    try:
        import ctypes
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def set_death_signal():
        prctl(1, int(signum))
    return set_death_signal


if __name__ == "__main__":
    if os.environ.get(CHILD) or os.environ.get(VERBOSE):
        run_child(sys.argv[1:])
    try:
        sys.exit(run_filtered(sys.argv[1:]))
    except KeyboardInterrupt:      # before the handlers were in place
        sys.exit(1)
