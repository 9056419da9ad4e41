"""What the software writes or measures without Blender: the coil–vertex evaluation and its plot,
glTF binary editing, the data strip under videos, the one-file web page and output-path checks.

Never imports bpy; matplotlib is imported inside the functions that draw.
"""
