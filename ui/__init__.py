from . import panels, animation_panel, labels_panel, slices_panel, cutters_panel
from ..paint import tool        # the Envelope Brush's tool and panel: the sidebar lists panels in registration order


def register():
    panels.register()
    tool.register()
    animation_panel.register()
    labels_panel.register()
    slices_panel.register()
    cutters_panel.register()


def unregister():
    cutters_panel.unregister()
    slices_panel.unregister()
    labels_panel.unregister()
    animation_panel.unregister()
    tool.unregister()
    panels.unregister()
