from . import panels, tool


def register():
    panels.register()
    tool.register()


def unregister():
    tool.unregister()
    panels.unregister()
