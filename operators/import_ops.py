"""File > Import > Medical Volume (MIDA): scan files -> .vdb -> a MIDA-rendered Volume object.

The work is bpy-free (volume/importing.py). In the UI the import runs in a
worker thread with progress in the status bar and Esc to cancel; from scripts,
headless and the command line `execute()` runs it inline. The scene is only
changed once the .vdb has been written completely.
"""

import os
import time

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, IntVectorProperty, StringProperty)
from bpy_extras.io_utils import ImportHelper
from mathutils import Matrix

from ..engine.volume_cache import bundled_openvdb
from ..volume import importing, orientation
from ..volume.importers import ImportCancelled, RawLayout, ReadOptions, ScanImportError, detect
from ..volume.importers.streams import DTYPES as RAW_DTYPES
from . import view_transform
from .window_presets import DEFAULT_CT_INSIDE, DEFAULT_CT_OUTSIDE, apply_window_preset

RAW_TYPES = [(t, t, f"{t} voxels") for t in RAW_DTYPES]


_series_menu = {"key": None, "items": []}
DEFAULT_SERIES = 'DEFAULT'
# The menu is built while the dialog draws: a bigger folder is not listed, nor one slower than this.
SERIES_FILE_LIMIT = 10000
SERIES_SECONDS = 2.0


def _series_items(self, context):
    """The DICOM series of the file or folder selected in the file browser, for the picker.
    Cached by path and modification time (and kept referenced, as Blender requires).
    Never raises and stays quick whatever the folder holds: a huge folder is not listed and
    the listing stops after SERIES_SECONDS (the Series UID field still picks any series)."""
    path = source_path(self.filepath, self.directory, self.files)
    try:
        key = (path, os.stat(path).st_mtime_ns, self.allow_external_files)
    except (OSError, ValueError):
        key = (path, None, self.allow_external_files)
    if key != _series_menu["key"]:
        default = "The chosen file's series; for a folder, the series with most slices"
        listed = []
        if key[1] is not None:
            try:
                listed = _listed_series(path, ReadOptions(allow_external_files=self.allow_external_files))
            except ImportCancelled:
                default += " (the folder is too big to list its series here: use Series UID)"
            except Exception as exc:    # noqa: BLE001 -- a hostile file must not break the dialog
                if not isinstance(exc, ScanImportError):
                    print(f"mida_paint: the Series menu could not list the series ({type(exc).__name__})")
        _series_menu["key"], _series_menu["items"] = key, [(DEFAULT_SERIES, "Default", default)] + listed
    return _series_menu["items"]


def _listed_series(path, options):
    """Menu items of the DICOM series under path ([] when it holds none); ImportCancelled
    when the folder holds more than SERIES_FILE_LIMIT entries or takes over SERIES_SECONDS."""
    if os.path.isdir(path):
        entries = (len(dirs) + len(files) for _root, dirs, files in os.walk(path))
    else:       # the reader lists a file's own folder, not below it
        entries = (1 for _entry in os.scandir(os.path.dirname(path) or "."))
    total = 0
    for n in entries:
        total += n
        if total > SERIES_FILE_LIMIT:
            raise ImportCancelled()
    if detect.detect_format(path) != detect.DICOM:
        return []
    from ..volume.importers import dicom
    deadline = time.monotonic() + SERIES_SECONDS

    def progress(done, total):
        if time.monotonic() > deadline:
            raise ImportCancelled()
    items = []
    for info in dicom.list_series(path, progress, options):
        uid = str(info.uid)
        if uid == DEFAULT_SERIES or not (len(uid) <= 64 and uid.isascii() and uid.isprintable()):
            continue        # not a UID the Series UID field could name either
        label = f"{info.modality} {info.description or 'series'} ({info.columns} x {info.rows} x {info.slice_count})"
        items.append((uid, _printable(label.strip(), 80), f"SeriesInstanceUID {uid}"))
    return items


def _printable(text, limit):
    """A menu label from file content: printable characters only, at most `limit` of them."""
    text = "".join(c if c.isprintable() else "?" for c in text)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def chosen_names(files):
    """The names of the files chosen in the file browser (its `files`), in its order."""
    return [f.name for f in files if f.name]


def source_path(filepath, directory, files=()):
    """The file or folder to import. The file browser sends the folder as `directory` and the files
    chosen in it as `files`: one file is that file; several are one stack's slices, so a TIFF stack
    is their folder and a DICOM series the first one's series (check_chosen refuses other formats);
    a folder chosen alone is the folder."""
    names = chosen_names(files)
    folder = os.path.normpath(bpy.path.abspath(directory)) if directory else ""
    if names and folder:
        first = os.path.join(folder, names[0])
        if len(names) > 1 and os.path.isfile(first) and detect.suffix_format(first) == detect.TIFF:
            return folder
        return first
    path = bpy.path.abspath(filepath)
    if (not filepath or path.endswith(os.sep) or os.path.isdir(path)) and folder:
        return folder
    return os.path.normpath(path)


def check_chosen(files, fmt):
    """ScanImportError where several files are chosen that are not the slices of one DICOM or TIFF
    series: a scan is one file, or one series, at a time."""
    names = chosen_names(files)
    if len(names) > 1 and fmt not in (detect.DICOM, detect.TIFF):
        raise ScanImportError(f"{len(names)} files are chosen ({names[0]}, {names[1]}{', ...' if len(names) > 2 else ''}): "
                              "MIDA imports one scan at a time. Choose one file, or the slices of one DICOM or "
                              "TIFF series")


def engine_hint(scene):
    """What to do where the scene renders with another engine than MIDA (the volume then shows as
    that engine draws a Blender volume, not as MIDA Paint does), as a list of at most one line."""
    if scene.render.engine == 'MIDA':
        return []
    return [f"the scene renders with {scene.render.engine.replace('BLENDER_', '').title()}: set Properties > "
            "Render > Render Engine to MIDA to see the volume drawn by MIDA Paint (F12 and Rendered shading)"]


def resolve_output_dir(output_dir, source):
    """Folder for the .vdb: output_dir ('//' = the .blend's folder). With an unsaved .blend,
    '//' means next to the source (a folder source: its parent). Returns (folder, note)."""
    if output_dir.startswith("//") and not bpy.data.filepath:
        source = os.path.normpath(source)
        base = os.path.dirname(source)
        folder = os.path.join(base, output_dir[2:]) if output_dir[2:] else base
        return folder, ("the .blend is not saved, so the .vdb was written next to the scan with an absolute "
                        "path; save the .blend and use File > External Data > Make Paths Relative")
    return bpy.path.abspath(output_dir), ""


def volume_filepath(vdb_path):
    """'//'-relative when the .blend is saved (and on the same drive), so it travels to a farm."""
    if bpy.data.filepath:
        try:
            return bpy.path.relpath(vdb_path)
        except ValueError:      # another drive on Windows
            pass
    return vdb_path


def apply_scan_look(settings, modality, units, value_range=None, outside_preset=DEFAULT_CT_OUTSIDE,
                    inside_preset=DEFAULT_CT_INSIDE):
    """A scan's first look, the same for an import and for a scene built from the .vdb it wrote
    (whose metadata keeps the modality and units): both regions' range from value_range, then a
    CT gets its window presets. Without a range or a CT preset the range is left to the histogram."""
    settings.modality, settings.units = modality, units
    if value_range is not None:
        for style in (settings.outside, settings.inside):
            style.range_low, style.range_high = value_range
    if modality == "CT":
        apply_window_preset(settings.outside, outside_preset)
        apply_window_preset(settings.inside, inside_preset)
    elif value_range is None:
        return
    settings.ranges_initialized = True


def add_volume_object(context, result, units_per_mm=orientation.DEFAULT_UNITS_PER_MM, keep_position=False,
                      outside_preset=DEFAULT_CT_OUTSIDE, inside_preset=DEFAULT_CT_INSIDE, source=""):
    """The Volume object of an import, placed by the documented rules, active and selected."""
    name = os.path.splitext(os.path.basename(result.vdb_path))[0]
    volume = bpy.data.volumes.new(name)
    volume.filepath = volume_filepath(result.vdb_path)
    settings = volume.mida
    settings.grid_name = result.grid_name
    settings.source = source
    apply_scan_look(settings, result.modality, result.units, result.percentile_range, outside_preset, inside_preset)
    obj = bpy.data.objects.new(name, volume)
    context.collection.objects.link(obj)
    cursor = context.scene.cursor.location
    obj.matrix_world = Matrix(orientation.object_matrix(
        result.index_to_patient, result.shape, units_per_mm, keep_position, tuple(cursor)).tolist())
    for other in context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return obj


class MIDA_OT_import_volume(bpy.types.Operator, ImportHelper):
    """Import a CT or MRI scan (DICOM folder or file, NIfTI, NRRD, MetaImage, TIFF stack, raw) as a VDB volume"""
    bl_idname = "mida.import_volume"
    bl_label = "Import Medical Volume"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ""
    filter_glob: StringProperty(default=detect.FILE_GLOB, options={'HIDDEN'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})
    # set by a drop on the viewport (FileHandler) and read by ImportHelper.invoke_popup; one scan per import:
    # a file of a DICOM series or numbered TIFF stack brings its whole series
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'})
    output_dir: StringProperty(
        name="VDB Folder", subtype='DIR_PATH', default="//",
        description="Folder the .vdb is written to; // is the .blend's folder (the volume refers to it by a "
        "relative path)")
    vdb_name: StringProperty(
        name="VDB Name", description="File name of the .vdb, without extension; empty takes the scan's name")
    if_exists: EnumProperty(
        name="If the VDB Exists",
        items=[('RENAME', "Keep Both", "Write a new numbered file next to the existing one"),
               ('OVERWRITE', "Overwrite", "Replace the existing file"),
               ('ERROR', "Cancel", "Stop and change nothing")],
        default='RENAME')
    units_per_mm: FloatProperty(
        name="Scale", description="Blender units per millimetre (0.001: one unit is one metre, true size)",
        default=orientation.DEFAULT_UNITS_PER_MM, min=1e-6, soft_max=1.0, precision=4, step=0.01)
    keep_position: BoolProperty(
        name="Scanner Position",
        description="Keep the scanner's coordinates (scans of one patient stay registered) instead of centring "
        "the volume on the 3D cursor")
    series: EnumProperty(
        name="Series", items=_series_items, options={'SKIP_SAVE'},
        description="DICOM series to import (the folder's series are listed when it is selected)")
    series_uid: StringProperty(
        name="Series UID", description="DICOM SeriesInstanceUID to import (for scripts; overrides Series); "
        "empty takes the chosen file's series, or for a folder the series with most slices")
    time_index: IntProperty(name="Time Point", description="Volume of a 4D file to import", default=0, min=0)
    orientation: StringProperty(
        name="Orientation",
        description="Override the file's axes: three letters for where index axes i, j, k point in the patient "
        "(L/R, P/A, S/I), e.g. LPI turns a scan read as LPS upside down; empty keeps the file's orientation "
        "(see docs/importing.md, Orientation override)")
    allow_external_files: BoolProperty(
        name="Allow External Files",
        description="Let a detached header (NRRD, MetaImage, DICOMDIR) reference files outside its folder; off by "
        "default, so a header cannot make the import read an unrelated file")
    outside_preset: StringProperty(
        name="Outside Window", default=DEFAULT_CT_OUTSIDE,
        description="Window preset for the outside style of a CT (other scans use percentiles)")
    inside_preset: StringProperty(
        name="Inside Window", default=DEFAULT_CT_INSIDE, description="Window preset for the inside style of a CT")
    raw_shape: IntVectorProperty(name="Dimensions", size=3, default=(0, 0, 0), min=0,
                                 description="Raw files: voxels along x (fastest in the file), y, z")
    raw_dtype: EnumProperty(name="Type", items=RAW_TYPES, default='uint16', description="Raw files: voxel type")
    raw_byte_order: EnumProperty(
        name="Byte Order", items=[('little', "Little Endian", ""), ('big', "Big Endian", "")], default='little')
    raw_spacing: FloatVectorProperty(name="Spacing (mm)", size=3, default=(1.0, 1.0, 1.0), min=1e-6)
    raw_header_bytes: IntProperty(name="Header Bytes", default=0, min=0,
                                  description="Raw files: bytes to skip before the voxels")
    use_background_job: BoolProperty(options={'HIDDEN', 'SKIP_SAVE'})

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column(heading="Placement")
        col.prop(self, "units_per_mm")
        col.prop(self, "keep_position")
        col = layout.column(heading="Output")
        col.prop(self, "output_dir")
        col.prop(self, "vdb_name")
        col.prop(self, "if_exists")
        col = layout.column(heading="Data")
        col.prop(self, "series")
        col.prop(self, "time_index")
        col.prop(self, "orientation")
        try:
            orientation.parse_override(self.orientation)
        except ScanImportError:
            col.label(text="Three letters, one each of L/R, P/A, S/I", icon='ERROR')
        col.prop(self, "allow_external_files")
        col.prop(self, "outside_preset")
        col.prop(self, "inside_preset")
        box = layout.box()
        box.label(text="Raw Binary")
        for name in ("raw_shape", "raw_dtype", "raw_byte_order", "raw_spacing", "raw_header_bytes"):
            box.prop(self, name)

    def invoke(self, context, event):
        self.use_background_job = True
        if self.filepath:       # dropped on the viewport (FileHandler): options popup, no file browser
            return self.invoke_popup(context)
        return ImportHelper.invoke(self, context, event)

    def read_options(self):
        return ReadOptions(
            series_uid=self.series_uid.strip() or (self.series if self.series != DEFAULT_SERIES else ""),
            time_index=self.time_index,
            raw=RawLayout(tuple(self.raw_shape), self.raw_dtype, self.raw_byte_order,
                          tuple(self.raw_spacing), self.raw_header_bytes),
            allow_external_files=self.allow_external_files, orientation=self.orientation)

    def prepare_job(self):
        """The ImportJob, or ScanImportError before anything is written."""
        options = self.read_options()
        orientation.parse_override(options.orientation)    # before the VDB folder is made
        source = source_path(self.filepath, self.directory, self.files)
        fmt = detect.detect_format(source)
        check_chosen(self.files, fmt)
        folder, self._note = resolve_output_dir(self.output_dir, source)
        # a missing folder is made by the job, which removes it again if the import fails
        if os.path.isdir(folder) and not os.access(folder, os.W_OK):
            raise ScanImportError(f"the VDB folder {folder} is not writable; choose another VDB Folder")
        stem = importing.safe_stem(self.vdb_name) if self.vdb_name.strip() else importing.scan_stem(source)
        # early feedback only: the job takes the name when the file is finished, so two jobs that
        # were given the same numbered name here end up with two files ('RENAME') or one error ('ERROR')
        out_path = importing.output_path(folder, stem, self.if_exists)
        return importing.ImportJob(bundled_openvdb(), source, out_path, options, fmt, if_exists=self.if_exists)

    def execute(self, context):
        self._note = ""
        try:
            job = self.prepare_job()
        except ScanImportError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if self.use_background_job and context.window is not None:
            return self._start_modal(context, job)
        job.run_and_record()
        return self._finish(context, job)

    def _finish(self, context, job):
        if job.cancelled:
            self.report({'INFO'}, "Import cancelled; nothing was written")
            return {'CANCELLED'}
        if job.error:
            self.report({'ERROR'}, job.error)
            return {'CANCELLED'}
        result = job.result
        obj = add_volume_object(context, result, self.units_per_mm, self.keep_position,
                                self.outside_preset, self.inside_preset, job.source)
        view_transform.follow_styles(context.scene)       # where MIDA Paint chose the scene's transform
        notes = result.warnings + ([self._note] if self._note else []) + engine_hint(context.scene)
        for warning in notes:
            self.report({'WARNING'}, warning)
        dims = " x ".join(map(str, result.shape))
        spacing = " x ".join(f"{s:.3g}" for s in result.spacing)
        kind = " ".join(filter(None, (detect.FORMAT_LABELS[result.fmt], result.modality)))
        self.report({'INFO'}, f"Imported {obj.name}: {kind} {dims} voxels of {spacing} mm -> {result.vdb_path}")
        return {'FINISHED'}

    # -- UI: worker thread, progress, Esc ------------------------------------------
    def _start_modal(self, context, job):
        self._job = job
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        job.start()
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
        if event.type != 'TIMER':
            return {'RUNNING_MODAL'} if event.type == 'ESC' else {'PASS_THROUGH'}
        percent = int(job.fraction * 100)
        context.window_manager.progress_update(percent)
        context.workspace.status_text_set(
            f"Importing {os.path.basename(job.source)}: {job.stage} {percent}%  (Esc to cancel)")
        if not job.done:
            return {'PASS_THROUGH'}
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        context.workspace.status_text_set(None)
        return self._finish(context, job)


class MIDA_FH_medical_volume(bpy.types.FileHandler):
    """Drag and drop of scan files into the 3D viewport"""
    bl_idname = "MIDA_FH_medical_volume"
    bl_label = "Medical Volume (MIDA)"
    bl_import_operator = MIDA_OT_import_volume.bl_idname
    bl_file_extensions = ";".join(s for s, _fmt in detect.SUFFIXES)

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == 'VIEW_3D'


def menu_import(self, context):
    self.layout.operator(MIDA_OT_import_volume.bl_idname, text="Medical Volume (MIDA)")
    self.layout.operator("mida.import_label_map", text="MIDA Label Map (segmentation)")     # label_ops


classes = (MIDA_OT_import_volume, MIDA_FH_medical_volume)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    _unregister()
