"""Anatomical meshes from files and scans: loading, cleaning and decimating, volumes, rigid and
non-rigid registration, the palate contour, and the tongue–palate distance of the collision.

May use scipy, trimesh and pymeshlab, always imported inside the functions that need them (a
stock Blender lacks them unless the extension bundles them); never imports bpy.
"""
