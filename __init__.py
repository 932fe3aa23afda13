"""MIDA Paint: explore CT and MRI volumes with Maximum Intensity Difference Accumulation."""

_modules = None


def _submodules():
    from . import props
    from .engine import render_engine
    from . import operators, paint, ui
    return (props, render_engine, operators, paint, ui)


def register():
    global _modules
    _modules = _submodules()
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules or ()):
        module.unregister()
