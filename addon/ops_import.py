"""Import operators, File > Import entries and drag-and-drop handlers (thin glue).

Each ``execute`` gathers its properties, reads the file with one ``ema_bvh``
reader (the recording import then runs ``ema_bvh.processing.process`` with the
chosen options) and hands the Recording to :func:`ema_rig.rigging.blender.coils.add_recording`.
A reader failure (``EmaFormatError``) is reported and the scene is left as it was.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import poll_file_object_drop

from .props import report_failure

LAYOUTS = (
    ("AUTO", "Auto", "Recognise the channel layout from the channel names"),
    ("MNGU0", "mngu0", "mngu0 EMA (EST_Track, <coil>_px/_py/_pz, centimetres)"),
    ("MOCHA", "MOCHA-TIMIT", "MOCHA-TIMIT midsagittal EST_Track"),
    ("ARTK", "ArTK", "EST_Track as written by ArTK"),
    ("GENERIC", "Generic", "Any EST_Track: coils taken from the channel names"),
)
UNITS = (
    ("AUTO", "Auto", "Unit the file or its layout implies"),
    ("MM", "mm", "Millimetres"),
    ("CM", "cm", "Centimetres"),
    ("M", "m", "Metres"),
    ("HUNDREDTH_MM", "0.01 mm", "Hundredths of a millimetre"),
)
_UNIT_NAMES = {"MM": "mm", "CM": "cm", "M": "m", "HUNDREDTH_MM": "0.01mm"}


#: Module of ``ema_bvh`` that defines each reader (used if the package does not export it).
_READER_MODULES = {"read_recording": "readers", "read_bvh": "bvh"}


def _reader(name: str) -> Callable:
    """An ``ema_bvh`` reader, imported only when an operator runs."""
    from .. import ema_bvh

    reader = getattr(ema_bvh, name, None)
    if reader is None:
        module = importlib.import_module(f"..ema_bvh.{_READER_MODULES[name]}", __package__)
        reader = getattr(module, name, None)
    if reader is None:
        raise ImportError(f"ema_rig.ema_bvh.{name} is not available in this version")
    return reader


def _import(op: bpy.types.Operator, context: bpy.types.Context, read: Callable[[], object]) -> set[str]:
    """Shared execute: read, add the recording, report; CANCELLED with an error report on bad input."""
    from ..rigging.blender.coils import add_recording

    path = Path(op.filepath)
    try:
        rec = read()
    except Exception as exc:
        return report_failure(op, exc)
    rec.meta.setdefault("path", str(path))
    coll = add_recording(rec, scene=context.scene, name=path.stem, set_frame_range=op.set_frame_range)
    settings = getattr(context.scene, "ema_rig", None)
    if settings is not None:
        settings.recording = coll
    share = 100.0 * (1.0 - rec.valid.mean()) if rec.valid.size else 0.0
    op.report(
        {"INFO"},
        f"Imported {path.name}: {rec.n_coils} coils, {rec.n_frames} samples at {rec.sample_rate:g} Hz "
        f"({rec.duration_s:.2f} s), {share:.1f}% invalid",
    )
    return {"FINISHED"}


class _FileImport:
    """File-browser behaviour shared by the import operators (drag-and-drop sets filepath first)."""

    filepath: StringProperty(name="File Path", subtype="FILE_PATH", options={"SKIP_SAVE", "HIDDEN"})
    set_frame_range: BoolProperty(
        name="Set Frame Range",
        description="Make the scene's frame range cover the whole recording",
        default=True,
    )

    def invoke(self, context: bpy.types.Context, _event: bpy.types.Event) -> set[str]:
        if self.properties.is_property_set("filepath"):
            return context.window_manager.invoke_props_dialog(self, confirm_text="Import", title=self.filepath)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class EMA_OT_import_recording(_FileImport, bpy.types.Operator):
    """Import an EMA recording (EST .ema, Carstens .pos/.amp, NDI Wave .tsv, MVIEW .mat) as animated coil empties"""

    bl_idname = "ema.import_recording"
    bl_label = "Import EMA Recording"
    bl_options = frozenset({"REGISTER", "UNDO"})

    filter_glob: StringProperty(default="*.ema;*.pos;*.amp;*.tsv;*.txt;*.mat", options={"HIDDEN"})
    layout: EnumProperty(name="Layout", description="Channel layout of EST_Track files", items=LAYOUTS)
    units: EnumProperty(name="Units", description="Unit of the positions in the file", items=UNITS)
    head_correct: StringProperty(
        name="Head Reference Coils",
        description="Comma-separated reference coils for head correction (3 or more; 2 for midsagittal "
        "data); empty = off",
        default="",
    )
    max_gap: FloatProperty(
        name="Max Gap", description="Fill gaps up to this length by interpolation (0 = off)",
        default=0.0, min=0.0, soft_max=0.5, unit="TIME_ABSOLUTE",
    )
    rms_max: FloatProperty(
        name="RMS Max", description="Mark samples with a larger Carstens rms invalid (0 = off)",
        default=0.0, min=0.0, soft_max=100.0,
    )
    filter_hz: FloatProperty(
        name="Low-pass (Hz)", description="Zero-phase Butterworth low-pass cutoff (0 = off)",
        default=0.0, min=0.0, soft_max=100.0,
    )
    resample_hz: FloatProperty(
        name="Resample (Hz)", description="Resample to this rate (0 = keep the file's rate)",
        default=0.0, min=0.0, soft_max=1000.0,
    )

    def execute(self, context: bpy.types.Context) -> set[str]:
        layout = None if self.layout == "AUTO" else self.layout.lower()
        units = _UNIT_NAMES.get(self.units)
        options = {
            "head_correct": self.head_correct.strip() or None,
            "max_gap_s": self.max_gap or None,
            "rms_max": self.rms_max or None,
            "filter_hz": self.filter_hz or None,
            "resample_hz": self.resample_hz or None,
        }

        def read() -> object:
            from ..ema_bvh.processing import process

            rec = _reader("read_recording")(self.filepath, layout=layout, units=units)
            return process(rec, **options)

        return _import(self, context, read)


class EMA_OT_import_bvh(_FileImport, bpy.types.Operator):
    """Import a multi-root or dummy-root BVH of EMA coils as animated coil empties"""

    bl_idname = "ema.import_bvh"
    bl_label = "Import EMA BVH"
    bl_options = frozenset({"REGISTER", "UNDO"})

    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})
    up: EnumProperty(
        name="Up Axis",
        description="Axis that points up in the BVH file",
        items=(("Y", "Y", "Y up (BVH convention)"), ("Z", "Z", "Z up (EMA convention)")),
    )
    scale: FloatProperty(
        name="Scale",
        description="Millimetres per BVH unit",
        default=1.0,
        min=1e-6,
        soft_max=1000.0,
    )
    rotation: EnumProperty(
        name="Rotation",
        description="How the rotation channels encode the coil axis",
        items=(
            ("EULER", "Euler", "Euler angles turning the End Site direction onto the coil axis"),
            ("NORMAL", "Normal", "Raw unit-normal components stored in the rotation channels"),
            ("NONE", "None", "Ignore rotation channels (positions only)"),
        ),
    )

    def execute(self, context: bpy.types.Context) -> set[str]:
        up, rotation = self.up.lower(), self.rotation.lower()
        return _import(
            self, context, lambda: _reader("read_bvh")(self.filepath, up=up, scale=self.scale, rotation=rotation)
        )


class EMA_FH_recording(bpy.types.FileHandler):
    bl_idname = "EMA_FH_recording"
    bl_label = "EMA recording"
    bl_import_operator = "ema.import_recording"
    bl_file_extensions = ".ema;.pos;.amp;.tsv;.txt;.mat"

    @classmethod
    def poll_drop(cls, context: bpy.types.Context) -> bool:
        return poll_file_object_drop(context)


class EMA_FH_bvh(bpy.types.FileHandler):
    bl_idname = "EMA_FH_bvh"
    bl_label = "EMA BVH"
    bl_import_operator = "ema.import_bvh"
    bl_file_extensions = ".bvh"

    @classmethod
    def poll_drop(cls, context: bpy.types.Context) -> bool:
        return poll_file_object_drop(context)


def _menu_import(self: bpy.types.Menu, _context: bpy.types.Context) -> None:
    self.layout.operator(EMA_OT_import_recording.bl_idname, text="EMA recording (.ema/.pos/.amp/.tsv/.txt/.mat)")
    self.layout.operator(EMA_OT_import_bvh.bl_idname, text="EMA BVH (.bvh)")


class EMA_OT_use_armature(bpy.types.Operator):
    """Use the bones of the active armature (from Blender's own BVH import) as EMA coils"""

    bl_idname = "ema.use_armature"
    bl_label = "Use Armature as Coils"
    bl_options = frozenset({"REGISTER", "UNDO"})

    scale: FloatProperty(
        name="Scale",
        description="Multiply the bone positions: 1 if the BVH was imported with Scale 0.001 "
        "(millimetres to metres), 0.001 if it was imported at Scale 1",
        default=1.0,
        min=1e-6,
        soft_max=1.0,
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        ob = context.active_object
        return ob is not None and ob.type == "ARMATURE"

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..rigging.blender.armature_coils import coils_from_armature

        try:
            coll = coils_from_armature(context.active_object, scale=self.scale, scene=context.scene)
        except Exception as exc:
            return report_failure(self, exc)
        settings = getattr(context.scene, "ema_rig", None)
        if settings is not None:
            settings.recording = coll
        self.report({"INFO"}, f"{len(coll.all_objects)} objects in {coll.name}")
        return {"FINISHED"}


CLASSES = (EMA_OT_import_recording, EMA_OT_import_bvh, EMA_OT_use_armature, EMA_FH_recording, EMA_FH_bvh)


def register_menus() -> None:
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)


def unregister_menus() -> None:
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
