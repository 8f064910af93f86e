"""sportreg Blender add-on: thin operators, panels and properties over the one pipeline."""

import bpy

from . import adapter  # noqa: F401  (bpy <-> core conversion)
from . import operators, operators_coaching, panels, run_driver, ui_results
from .properties import SportregSceneProperties

classes = (SportregSceneProperties, *operators.classes, *operators_coaching.classes, *panels.classes)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.sportreg = bpy.props.PointerProperty(type=SportregSceneProperties)
    bpy.app.handlers.frame_change_post.append(ui_results.on_frame_change)


def unregister():
    run_driver.cancel_running_job()
    for handler in [h for h in bpy.app.handlers.frame_change_post if h.__name__ == "on_frame_change"
                    and h.__module__ == ui_results.__name__]:
        bpy.app.handlers.frame_change_post.remove(handler)
    del bpy.types.Scene.sportreg
    _unregister_classes()
