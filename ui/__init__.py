from . import panels, tool, animation_panel


def register():
    panels.register()
    tool.register()
    animation_panel.register()


def unregister():
    animation_panel.unregister()
    tool.unregister()
    panels.unregister()
