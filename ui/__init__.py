from . import panels, tool, animation_panel, labels_panel


def register():
    panels.register()
    tool.register()
    animation_panel.register()
    labels_panel.register()


def unregister():
    labels_panel.unregister()
    animation_panel.unregister()
    tool.unregister()
    panels.unregister()
