"""The bpy layer: properties, preferences, operators, panel, live preview. ``register()`` registers the
class lists module by module in dependency order; ``unregister()`` undoes it in reverse. The modules are
imported there, not with the package, so its bpy-free modules (invocation.py, output_files.py) load
without Blender's Python module: the CLI checks its input before loading it."""

from __future__ import annotations


def _classes():
    from . import operators, panel, preferences, presets

    return (*preferences.CLASSES, *operators.CLASSES, *presets.CLASSES, *panel.CLASSES)


def register():
    import bpy

    from . import live_preview, properties

    properties.register()
    for cls in _classes():
        bpy.utils.register_class(cls)
    live_preview.register()


def unregister():
    import bpy

    from . import live_preview, properties

    live_preview.unregister()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
    properties.unregister()
