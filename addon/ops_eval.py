"""Evaluate, glTF export and label operators (thin glue over :mod:`ema_rig.rigging`).

Each gathers its properties, calls one library function and reports.  Errors
are reported and return CANCELLED; the library functions leave the scene as it
was when they fail (the evaluation only stores its mean r once it succeeded).
"""

from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty

from ..ema_bvh.errors import SettingsError
from .props import active_recording, poll_recording, report_failure


def _rig_collection(context: bpy.types.Context) -> bpy.types.Collection | None:
    from ..rigging.blender.rig import rig_collections

    recording = active_recording(context.scene)
    found = rig_collections(recording) if recording is not None else []
    return found[0] if found else None


def _poll_rig(cls: type[bpy.types.Operator], context: bpy.types.Context) -> bool:
    if _rig_collection(context) is None:
        cls.poll_message_set("Build a rig first")
        return False
    return True


def _file_name(context: bpy.types.Context, suffix: str) -> str:
    """``<recording>_<suffix>``, the default file name."""
    from ..rigging.blender.coils import recording_info

    name = str(recording_info(active_recording(context.scene)).get("name", "rig"))
    return f"{bpy.path.clean_name(name)}_{suffix}"


def _beside_blend(context: bpy.types.Context, suffix: str) -> str:
    """The default file in the saved .blend's folder, else '' (the file browser asks)."""
    if not bpy.data.filepath:
        return ""
    return str(Path(bpy.path.abspath("//")) / _file_name(context, suffix))


class _SaveFile:
    """A file written from the active recording's rig: next to the saved .blend by default; an unsaved file
    (or Shift) opens the file browser."""

    filepath: StringProperty(name="File Path", subtype="FILE_PATH", options={"SKIP_SAVE"})
    _suffix = ""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_rig(cls, context)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.filepath:
            self.filepath = _beside_blend(context, self._suffix)
        if self.filepath and not getattr(event, "shift", False):
            return self.execute(context)
        self.filepath = self.filepath or _file_name(context, self._suffix)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def target(self, context: bpy.types.Context) -> Path:
        """The absolute path to write, with the operator's extension."""
        path = self.filepath or _beside_blend(context, self._suffix)
        if not path:
            raise SettingsError("choose a file or save the .blend first (files go next to it)")
        path, ext = Path(bpy.path.abspath(path)), Path(self._suffix).suffix
        return path if path.suffix.lower() == ext else path.with_suffix(ext)


class EMA_OT_evaluate_rig(_SaveFile, bpy.types.Operator):
    """Measure how closely the rig follows the coils (Pearson r, offsets); write JSON and a plot"""

    bl_idname = "ema.evaluate_rig"
    bl_label = "Evaluate Rig"
    bl_options = frozenset({"REGISTER", "UNDO"})

    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    plot: BoolProperty(name="Plot", description="Also write the coil vs vertex plot as PNG (needs matplotlib)",
                       default=True)
    samples: IntProperty(name="Samples", description="Evaluate at most this many evenly spread samples",
                         default=4000, min=2, soft_max=20000)
    leave_out: StringProperty(name="Leave Out", default="NONE",
                              description="A tongue role (tongue_blade, …) to leave unhooked in a rebuilt rig "
                                          "and predict from the mesh; NONE evaluates the rig as built")
    _suffix = "evaluation.json"

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.evaluate import save_evaluation

        try:
            path = self.target(context)
            plot = path.with_suffix(".png") if self.plot else None
            if plot is not None:
                try:
                    import matplotlib  # noqa: F401
                except ImportError:
                    plot = None
                    self.report({"WARNING"}, "No plot: matplotlib is not installed in Blender's Python")
            left = None if self.leave_out in ("", "NONE") else self.leave_out
            meshes = None
            if left is not None:
                from .rig_spec import mesh_arrays_from_props

                meshes = mesh_arrays_from_props(context.scene.ema_rig.rig, active_recording(context.scene))
            result, _ = save_evaluation(active_recording(context.scene), path, plot, frames=self.samples,
                                        leave_out=left, meshes=meshes)
        except Exception as exc:
            return report_failure(self, exc)
        mean_r, offset = result["mean_r"], result["mean_offset_mm"]
        r_text = "n/a" if mean_r is None else f"{mean_r:.3f}"
        off_text = "n/a" if offset is None else f"{offset:.2f} mm"
        self.report({"INFO"}, f"Mean r {r_text}, mean offset {off_text} ({result['samples_used']} samples): "
                              f"{path.name}" + (f", {plot.name}" if plot else ""))
        lo = result.get("leave_out")
        if lo and lo["rig"]["mean_mm"] is not None:
            self.report({"INFO"}, f"Left out {lo['role']}: rig {lo['rig']['mean_mm']:.2f} mm, interpolation "
                                  f"{lo['interpolation']['mean_mm']:.2f} mm, median fit "
                                  f"{lo['interpolation_median']['mean_mm']:.2f} mm mean error")
        return {"FINISHED"}


class EMA_OT_export_gltf(_SaveFile, bpy.types.Operator):
    """Bake the rig and export it as glTF 2.0 binary: skinned tongue, animated mandible, maxilla, coils"""

    bl_idname = "ema.export_gltf"
    bl_label = "Export glTF"
    bl_options = frozenset({"REGISTER", "UNDO"})

    filter_glob: StringProperty(default="*.glb", options={"HIDDEN"})
    frame_step: IntProperty(name="Frame Step", description="Key every this many scene frames", default=1,
                            min=1, soft_max=10)
    coil_markers: BoolProperty(name="Coil Markers", description="Include the coil marker spheres", default=True)
    _suffix = "rig.glb"

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.export import export_gltf, export_notes

        try:
            path = self.target(context)
            recording = active_recording(context.scene)
            out = export_gltf(recording, path, frame_step=self.frame_step, markers=self.coil_markers)
            notes = export_notes(recording)
        except Exception as exc:
            return report_failure(self, exc)
        self.report({"INFO"}, f"Exported {out.name} ({out.stat().st_size / 1e6:.2f} MB)")
        if notes:
            self.report({"WARNING"}, "; ".join(notes))
        return {"FINISHED"}


class EMA_OT_add_labels(bpy.types.Operator):
    """Add a timeline marker at the start of every label of a .lab / TextGrid file"""

    bl_idname = "ema.add_labels"
    bl_label = "Add Labels"
    bl_options = frozenset({"REGISTER", "UNDO"})

    filepath: StringProperty(name="File Path", subtype="FILE_PATH", options={"SKIP_SAVE"})
    filter_glob: StringProperty(default="*.lab;*.TextGrid;*.txt", options={"HIDDEN"})
    offset_s: FloatProperty(name="Audio Offset", description="Audio time minus EMA time (s): > 0 when the "
                            "audio started first", default=0.0, unit="TIME_ABSOLUTE")
    replace: BoolProperty(name="Replace", description="Remove the markers of earlier labels first", default=True)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_recording(cls, context)

    def invoke(self, context: bpy.types.Context, _event: bpy.types.Event) -> set[str]:
        from ..rigging.blender.labels import label_file_for

        if not self.filepath:
            found = label_file_for(active_recording(context.scene))
            self.filepath = str(found) if found is not None else ""
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.labels import add_labels_for_recording

        try:
            if not self.filepath:
                raise SettingsError("choose a label file (.lab, .TextGrid)")
            markers = add_labels_for_recording(context.scene, active_recording(context.scene),
                                               bpy.path.abspath(self.filepath), offset_s=self.offset_s,
                                               replace=self.replace)
        except Exception as exc:
            return report_failure(self, exc)
        self.report({"INFO"}, f"Added {len(markers)} label markers from {Path(self.filepath).name}")
        return {"FINISHED"}


CLASSES = (EMA_OT_evaluate_rig, EMA_OT_export_gltf, EMA_OT_add_labels)
