"""Per-volume messages of the last frame, shown in the MIDA panel."""

_errors = {}
_reported = set()


def begin_frame():
    _errors.clear()


def set_error(name, message):
    """Record a message; True the first time this (name, message) is seen, to report it once."""
    _errors[name] = message
    key = (name, message)
    if key in _reported:
        return False
    _reported.add(key)
    return True


def error_for(name):
    return _errors.get(name, "")
