"""sportreg Blender add-on: thin operators, a panel and properties over the one pipeline."""

import bpy

from . import adapter  # noqa: F401  (bpy <-> core conversion)
from .operators import SPORTREG_OT_import_reference
from .panels import SPORTREG_PT_main
from .properties import SportregSceneProperties

classes = (SportregSceneProperties, SPORTREG_OT_import_reference, SPORTREG_PT_main)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.sportreg = bpy.props.PointerProperty(type=SportregSceneProperties)


def unregister():
    del bpy.types.Scene.sportreg
    _unregister_classes()
