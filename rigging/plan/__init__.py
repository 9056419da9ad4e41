"""What rig to build: the settings (:mod:`.spec`) and the rig's design from a recording and its
meshes (:mod:`.rig_plan`), computed without Blender and handed to :mod:`..blender.rig` to build.
"""
