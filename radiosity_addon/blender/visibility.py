"""Which objects take part in a bake: those Cycles would render, among those the viewport
depsgraph evaluates.

The bake reads the viewport's evaluated depsgraph, which shows what the viewport shows.
Cycles renders by other rules, and the bake is meant to give what a Cycles bake gives, so:

- an object or collection disabled in renders (camera icon), a view-layer-excluded
  collection, an instancer whose *Show Instancer: Render* is off, and the original of an
  object instanced on its parent's vertices or faces (Blender renders only the
  instances) are left out, as in a render;
- an object the viewport hides but a render shows (eye or monitor icon) cannot be read
  from the viewport's depsgraph: it is left out, and the bake says so.

A loop over objects and collections only (never over faces).
"""
from __future__ import annotations

#: Parent instancing types whose children Blender renders only as instances.
_INSTANCES_CHILDREN = {"VERTS", "FACES"}


def _instanced_child(ob):
    """Whether ``ob`` is instanced on its parent's vertices or faces (then renders show
    only the instances, not ``ob`` at its own place)."""
    parent = ob.parent
    return parent is not None and getattr(parent, "instance_type", "NONE") in _INSTANCES_CHILDREN


class Visibility:
    def __init__(self, view_layer):
        self.view_layer = view_layer
        self._in_render = set()          # objects in a render-enabled, included collection
        stack = [view_layer.layer_collection]
        while stack:
            lc = stack.pop()
            if lc.exclude or getattr(lc.collection, "hide_render", False):
                continue
            self._in_render.update(o.as_pointer() for o in lc.collection.objects)
            stack.extend(lc.children)
        self.not_rendered = []           # names: shown in the viewport, left out like Cycles

    def renders(self, ob, instanced=False, instancer=False):
        """Whether a render shows original object ``ob`` itself (``instanced``: as an
        instance, so its own collections do not matter: instanced collections are often
        excluded from the view layer; ``instancer``: whether it renders its instances)."""
        if ob.hide_render:
            return False
        if instanced:
            return True
        if ob.as_pointer() not in self._in_render:
            return False
        if instancer:
            return True
        if getattr(ob, "is_instancer", False) and not getattr(ob, "show_instancer_for_render", True):
            return False
        return not _instanced_child(ob)

    def take(self, ob, instanced=False, instancer=False):
        """``renders``, and note an object left out that the viewport shows."""
        if self.renders(ob, instanced, instancer):
            return True
        if _instanced_child(ob):
            return False                 # rendered as its parent's instances: nothing to say
        if ob.name not in self.not_rendered:
            self.not_rendered.append(ob.name)
        return False

    def hidden_in_viewport(self, types):
        """Names of objects of these types that a render shows but the viewport hides."""
        out = []
        for ob in self.view_layer.objects:
            if ob.type in types and self.renders(ob) and not ob.visible_get(view_layer=self.view_layer):
                out.append(ob.name)
        return out

    def warnings(self, types):
        msgs = []
        if self.not_rendered:
            msgs.append("left out because renders do not show them (as in Cycles): "
                        + ", ".join(sorted(self.not_rendered)))
        hidden = self.hidden_in_viewport(types)
        if hidden:
            msgs.append("hidden in the viewport, so left out (a render would show them; "
                        "unhide them to let them cast and reflect light): " + ", ".join(sorted(hidden)))
        return msgs
