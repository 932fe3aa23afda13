"""One click of a picking operator: the window's cursor changes until the user clicks (a left press:
the operator's clicked(context, event) handles it) or cancels (Esc, right button). A mixin for
operators whose invoke() waits for the click; their execute() takes what the click gives as
arguments, so scripts and tests need no click."""


class ClickOnce:
    pick_cursor = 'EYEDROPPER'      # the window's cursor while waiting

    def invoke(self, context, event):
        context.window.cursor_modal_set(self.pick_cursor)
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type in {'ESC', 'RIGHTMOUSE'}:
            context.window.cursor_modal_restore()
            return {'CANCELLED'}
        if event.type != 'LEFTMOUSE' or event.value != 'PRESS':
            return {'RUNNING_MODAL'}
        context.window.cursor_modal_restore()
        return self.clicked(context, event)
