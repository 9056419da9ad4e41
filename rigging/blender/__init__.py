"""Everything that needs Blender: coils and their keys, the rig, collision modifiers, evaluation
from the evaluated meshes, kinematics and labels in the scene, live mode, rendering and export.

The only part of ``rigging`` that imports ``bpy`` and ``mathutils``; each module takes its
numbers from :mod:`..geometry`, :mod:`..plan` and :mod:`..outputs`.
"""
