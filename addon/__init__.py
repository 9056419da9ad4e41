"""Blender operators, panels and properties: thin glue over :mod:`ema_rig.rigging`."""
