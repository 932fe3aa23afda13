"""Per-volume messages of the last frame (errors, and notes such as a downsampled
render), shown in the MIDA panel and reported once each."""

_errors = {}
_notes = {}
_reported = set()


def begin_frame():
    _errors.clear()
    _notes.clear()


def clear():
    """Forget every message, those already reported too (a session's state; tests start from it)."""
    begin_frame()
    _reported.clear()


def _record(store, kind, name, message):
    """Store the message; True the first time this (kind, name, message) is seen."""
    store[name] = message
    key = (kind, name, message)
    if key in _reported:
        return False
    _reported.add(key)
    return True


def set_error(name, message):
    return _record(_errors, "error", name, message)


def set_note(name, message):
    return _record(_notes, "note", name, message)


def error_for(name):
    return _errors.get(name, "")


def note_for(name):
    return _notes.get(name, "")


def new_notes():
    """(name, note) pairs recorded this frame that have not been handed out before."""
    fresh = [(name, note) for name, note in _notes.items() if ("reported", name, note) not in _reported]
    _reported.update(("reported", name, note) for name, note in fresh)
    return fresh
