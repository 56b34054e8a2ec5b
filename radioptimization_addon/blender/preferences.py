"""Add-on preferences (per user, not in the .blend): threads, limits and the live preview."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..engine.problem import SETTING_RANGES

# The top package: "radioptimization_addon" from the repo, "bl_ext.<repo>.radioptimization_addon" installed.
ADDON_ID = __package__.rpartition(".blender")[0]


class RADIOPT_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    threads: IntProperty(name="Threads", default=0, min=0, max=SETTING_RANGES["threads"].hi,
                         description="Ray-casting threads (0: all cores)")
    max_elements: IntProperty(name="Element Limit", default=250_000, min=SETTING_RANGES["max_elements"].lo,
                              max=SETTING_RANGES["max_elements"].hi,
                              description="Refuse to mesh a scene into more radiosity elements than this")
    live_preview: BoolProperty(
        name="Live Preview", default=True,
        description="While only light powers change, update the Radiosity colours from the cached baseline",
    )
    live_interval: FloatProperty(name="Preview Interval", default=0.05, min=0.0, max=2.0, unit="TIME_ABSOLUTE",
                                 description="Shortest time between two live preview updates (seconds)")

    spot_cone: EnumProperty(
        name="Spot Cone", default="closest",
        items=[("closest", "Closest Cone", "Applied cos^n spots get the closest Blender cone: EEVEE shows about the "
                "right beam; Cycles renders cos^n exactly inside it and loses only the tail below 0.5% of the peak "
                "(at most 0.5% of the flux)"),
               ("full", "Full Hemisphere", "Applied cos^n spots get a 180° cone: Cycles renders cos^n over the whole "
                "hemisphere (exact flux); EEVEE shows a flat hemisphere")],
        description="How Apply sets the Blender cone of an optimized cos^n spot",
    )

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "spot_cone")
        layout.prop(self, "threads")
        layout.prop(self, "max_elements")
        layout.prop(self, "live_preview")
        row = layout.row()
        row.active = self.live_preview
        row.prop(self, "live_interval")


class _Defaults:
    """What ``get()`` returns when the add-on is registered without being enabled as an add-on (tests,
    scripts that call ``register()`` directly): the declared defaults."""

    threads = 0
    max_elements = 250_000
    live_preview = True
    live_interval = 0.05
    spot_cone = "closest"


def get(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    if addon is not None and addon.preferences is not None:
        return addon.preferences
    return _Defaults


CLASSES = (RADIOPT_AP_preferences,)
