"""Blender extension entry point: hands registration over to ``sportreg_addon``."""


def register():
    from .sportreg_addon import register as _register
    _register()


def unregister():
    from .sportreg_addon import unregister as _unregister
    _unregister()
