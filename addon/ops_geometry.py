"""Geometry operators (thin glue): fit a maxilla mesh onto the EMA palate contour; clean and decimate a mesh.

Both gather their inputs, call one library function (:func:`~..rigging.mesh.registration.register_maxilla_to_palate_contour`,
:func:`~..rigging.blender.mesh_prep.prepare_mesh_in_blender`: Blender's Decimate, no pymeshlab) and report; on failure they report
the error and return CANCELLED with the scene untouched (nothing is written
before the library call has returned).  World space is the recording's frame
times ``scale_m_per_mm`` (Blender metres by default).
"""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty
from mathutils import Matrix

from ..ema_bvh.errors import SettingsError
from ..rigging.blender.coils import recording_info
from .props import active_recording, report_failure
from .rig_spec import REGISTERED_PROP

__all__ = ["CLASSES", "RMS_PROP", "incisal_point", "recording_palate"]

#: Custom property on a registered maxilla: the fit's RMS residual (mm), shown in the panel.
RMS_PROP = "ema_registration_rms_mm"
#: Points of the palate contour, evenly spaced by arc length (so the fit weighs the palate evenly).
CONTOUR_POINTS = 64



def incisal_point(vertices: np.ndarray, midline_x: float, band_mm: float = 3.0, front_mm: float = 5.0) -> np.ndarray:
    """Incisal point of a maxilla (mm): the lowest vertex within ``front_mm`` of the most anterior one, on the midline.

    Midline: within ``band_mm`` of x = ``midline_x``.  On a maxilla with teeth
    the most anterior midline point is the incisor crown (or the nasal spine
    just above it) and the lowest point just behind it the incisal edge.
    """
    v = np.asarray(vertices, dtype=float)
    near = v[np.abs(v[:, 0] - float(midline_x)) <= band_mm]
    if not len(near):
        raise SettingsError(f"no maxilla vertex within {band_mm:g} mm of its midline x = {midline_x:.1f} mm")
    front = near[near[:, 1] <= near[:, 1].min() + front_mm]
    return front[int(np.argmin(front[:, 2]))].copy()


def recording_palate(scene: bpy.types.Scene, recording: bpy.types.Collection,
                     ) -> tuple[np.ndarray, np.ndarray | None]:
    """``(palate contour (N, 3) mm, upper-incisor coil median (3,) mm or None)`` of a recording collection.

    Roles: the Rig panel's table, else the coils' ``ema_role`` / names.
    """
    from ..rigging.blender.rig_read import recording_from_collection
    from ..rigging.geometry.roles import TONGUE_ROLES, coil_median
    from ..rigging.mesh.palate import palate_contour
    from .props_rig import table_roles
    from .rig_spec import detected_roles

    rec, _ = recording_from_collection(recording, scene)
    roles = table_roles(scene.ema_rig.rig) or detected_roles(recording, require_tongue=False)
    if not any(r in roles for r in TONGUE_ROLES):
        raise SettingsError("no tongue coils: assign the tongue roles in the Rig panel's role table")
    contour = palate_contour(rec, roles, n_points=CONTOUR_POINTS)
    incisor = None
    coil = roles.get("upper_incisor")
    if coil in rec.coils:
        median = coil_median(rec, rec.index(coil))  # NaN when the coil is never valid
        incisor = median if np.isfinite(median).all() else None
    return contour, incisor


def _mm_to_world(matrix_mm: np.ndarray, scale_m_per_mm: float) -> Matrix:
    """A rigid mm → mm matrix as the same motion in world units (translation × scale)."""
    m = np.array(matrix_mm, dtype=float)
    m[:3, 3] *= scale_m_per_mm
    return Matrix(m.tolist())


class EMA_OT_register_maxilla(bpy.types.Operator):
    """Move the chosen maxilla object onto the palate contour of the active recording (tongue coils' upper hull)"""

    bl_idname = "ema.register_maxilla"
    bl_label = "Register to EMA"
    bl_options = frozenset({"REGISTER", "UNDO"})

    planar: BoolProperty(name="In-Plane Only", default=True,
                         description="Fit only a rotation about the left-right axis and a shift in the "
                                     "midsagittal plane (a single contour barely constrains the rest)")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if getattr(context.scene, "ema_rig", None) is None or active_recording(context.scene) is None:
            cls.poll_message_set("Import an EMA recording first")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.parts import object_mesh_mm
        from ..rigging.mesh.registration import (
            midsagittal_x,
            register_maxilla_to_palate_contour,
            turn_warning,
        )

        scene = context.scene
        settings = scene.ema_rig
        recording = active_recording(scene)
        maxilla = settings.maxilla
        if maxilla is None or maxilla.type != "MESH":
            self.report({"ERROR"}, "Choose the maxilla mesh object in the Geometry panel first")
            return {"CANCELLED"}
        scale = float(recording_info(recording).get("scale_m_per_mm", 0.001)) or 0.001
        try:
            contour, incisor = recording_palate(scene, recording)
            v, f = object_mesh_mm(maxilla, scale_m_per_mm=scale, depsgraph=context.evaluated_depsgraph_get())
            mid = midsagittal_x(v, f)
            landmarks = None
            if settings.use_incisor and incisor is not None:
                landmarks = (incisal_point(v, mid)[None], incisor[None])
            reg = register_maxilla_to_palate_contour((v, f), contour, planar=self.planar, landmarks=landmarks,
                                                     midline_x=mid)
        except Exception as exc:
            return report_failure(self, exc)
        if not np.all(np.isfinite(reg.matrix)):
            self.report({"ERROR"}, "registration did not converge (non-finite matrix)")
            return {"CANCELLED"}
        motion = _mm_to_world(reg.matrix, scale)
        carried = []
        if settings.carry_selected:
            carried = [ob for ob in context.selected_objects if ob.type == "MESH" and ob != maxilla]
        for ob in (maxilla, *carried):
            ob.matrix_world = motion @ ob.matrix_world
            ob[REGISTERED_PROP] = True  # the rig uses it where it is (not moved with a tongue mesh's placement)
        maxilla[RMS_PROP] = float(reg.rms_mm)
        note = "incisor landmark" if landmarks is not None else "no landmark"
        extra = f", carried {len(carried)} object(s)" if carried else ""
        self.report({"INFO"}, f"Registered {maxilla.name}: rms {reg.rms_mm:.2f} mm, "
                              f"{100 * reg.inlier_fraction:.0f} % inliers ({note}){extra}")
        warning = turn_warning(reg)
        if warning:
            self.report({"WARNING"}, warning[0].upper() + warning[1:])
        return {"FINISHED"}



class EMA_OT_prepare_mesh(bpy.types.Operator):
    """Clean the active mesh object (merge duplicates, drop specks) and decimate it to a vertex budget.

    The object gets a new mesh (materials kept; UVs, vertex groups and shape keys are not carried over)
    """

    bl_idname = "ema.prepare_mesh"
    bl_label = "Clean and Decimate"
    bl_options = frozenset({"REGISTER", "UNDO"})

    target_vertices: IntProperty(name="Target Vertices", default=7000, min=4,
                                 description="Vertex count to decimate to (meshes already below it are only cleaned)")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        ob = context.active_object
        if ob is None or ob.type != "MESH":
            cls.poll_message_set("Make a mesh object active")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.mesh_prep import prepare_object

        scale = float(recording_info(active_recording(context.scene)).get("scale_m_per_mm", 0.001)) or 0.001
        ob = context.active_object
        try:
            r = prepare_object(ob, int(self.target_vertices), scale_m_per_mm=scale, scene=context.scene)
        except Exception as exc:
            return report_failure(self, exc)
        self.report({"INFO"}, f"{ob.name}: {r['input_vertices']} → {r['vertices']} vertices, Hausdorff max "
                              f"{r['hausdorff_max_mm']:.2f} mm, mean {r['hausdorff_mean_mm']:.3f} mm")
        return {"FINISHED"}


CLASSES = (EMA_OT_register_maxilla, EMA_OT_prepare_mesh)
