"""DICOM SEG (Segmentation Storage) files as label maps: written here with pydicom itself (1-bit
frames packed by pydicom.pixels.pack_bits, 8-bit FRACTIONAL frames), frames shuffled, one segment
sparse, segments overlapping; read through label_io.import_label_map and `mida import --labels-for`.

Truth is the test's own numpy masks on the scan's lattice (AFFINE, SHAPE of test_label_import):
the label of a voxel is the highest segment number whose mask holds it, looked up on the scan's
dense grid by test_label_import.assert_lands through the scan's own matrix."""

import os

import numpy as np
import pytest
from pydicom.dataset import Dataset
from pydicom.pixels import pack_bits
from pydicom.uid import DeflatedExplicitVRLittleEndian, RLELossless, SegmentationStorage, generate_uid

from scan_files import dicom_dataset, write_dicom_series
from test_label_import import (AFFINE, SHAPE, assert_lands, labels_volume, listing, openvdb,  # noqa: F401
                               run_main, scan_vdb, shifted)

from mida_paint.volume import colour_tables, vdb
from mida_paint.volume.importers import ScanImportError, detect, dicom_seg, references
from mida_paint.segmentation import label_io

RED_LAB = (34891, 53480, 50167)         # sRGB red: CIELab (53.24, 80.09, 67.20), D65, DICOM-scaled
GREY_LAB = (32768, 32896, 32896)        # L* 50, a* = b* = 0: sRGB 0.466 (119 of 255)
SEGMENTS = [(1, "liver", RED_LAB), (2, "spleen", None), (3, "unused", None), (4, "left kidney", GREY_LAB)]


def segment_masks(shape=SHAPE):
    """{segment number: bool [i, j, k]}: segment 2 only on slices 2 and 5 (sparse, a gap of three
    slices), segment 4 overlapping segment 1 in a block; no segment on slice 0."""
    data = labels_volume(shape, values=(1, 2, 4), seed=3)
    masks = {v: data == v for v in (1, 2, 4)}
    keep = np.zeros(shape[2], bool)
    keep[[2, 5]] = True
    masks[2] &= keep[None, None, :]
    masks[2][3:6, 2:5, 2] = True
    masks[2][6:9, 4:8, 5] = True
    masks[4][2:5, 3:6, 3:5] = True
    masks[1][1:4, 2:4, 3] = True        # under segment 4's block in part: an overlap
    for m in masks.values():
        m[:, :, 0] = False
    return masks


def truth(masks, shape=SHAPE):
    """The label of each voxel: the highest segment number holding it (the later segment wins)."""
    data = np.zeros(shape, np.int64)
    for number in sorted(masks):
        data[masks[number]] = number
    return data


def seg_dataset(masks, affine=AFFINE, segments=SEGMENTS, seed=0, seg_type="BINARY", empty_frames=((1, 7),)):
    """A SEG dataset as dcmqi/highdicom write one: one frame per (segment, slice) that holds voxels
    (plus `empty_frames`), shuffled; geometry in the functional groups."""
    rng = np.random.default_rng(seed)
    ni, nj, nk = next(iter(masks.values())).shape
    ds = dicom_dataset(nj, ni, generate_uid(), modality="SEG", sop_class=SegmentationStorage)
    ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID = generate_uid()
    ds.SegmentationType = seg_type
    if seg_type == "FRACTIONAL":
        ds.SegmentationFractionalType, ds.MaximumFractionalValue = "PROBABILITY", 200
        ds.BitsAllocated, ds.BitsStored, ds.HighBit = 8, 8, 7
    else:
        ds.BitsAllocated, ds.BitsStored, ds.HighBit = 1, 1, 0
    ds.PixelRepresentation = 0
    ds.ImageType = ["DERIVED", "PRIMARY"]
    ds.ContentLabel = "SEGMENTATION"
    items = []
    for number, label, lab in segments:
        item = Dataset()
        item.SegmentNumber, item.SegmentLabel, item.SegmentAlgorithmType = number, label, "MANUAL"
        if lab is not None:
            item.RecommendedDisplayCIELabValue = list(lab)
        items.append(item)
    ds.SegmentSequence = items
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    shared = Dataset()
    orient = Dataset()
    orient.ImageOrientationPatient = [float(x) for x in (*(affine[:3, 0] / spacing[0]), *(affine[:3, 1] / spacing[1]))]
    measures = Dataset()
    measures.PixelSpacing = [float(spacing[1]), float(spacing[0])]
    measures.SliceThickness = float(spacing[2])
    measures.SpacingBetweenSlices = float(spacing[2])
    shared.PlaneOrientationSequence, shared.PixelMeasuresSequence = [orient], [measures]
    ds.SharedFunctionalGroupsSequence = [shared]
    frames = [(n, k) for n in sorted(masks) for k in range(nk) if masks[n][:, :, k].any()] + list(empty_frames)
    frames = [frames[i] for i in rng.permutation(len(frames))]
    per_frame, pixels = [], []
    for n, k in frames:
        item = Dataset()
        position, ident = Dataset(), Dataset()
        position.ImagePositionPatient = [float(x) for x in affine[:3, :3] @ (0, 0, k) + affine[:3, 3]]
        ident.ReferencedSegmentNumber = n
        item.PlanePositionSequence, item.SegmentIdentificationSequence = [position], [ident]
        per_frame.append(item)
        inside = masks[n][:, :, k].T        # a frame is rows (j) x columns (i)
        if seg_type == "FRACTIONAL":        # members at least half of 200, the others below
            values = np.where(inside, rng.integers(100, 201, inside.shape), rng.integers(0, 100, inside.shape))
            pixels.append(values.astype(np.uint8))
        else:
            pixels.append(inside.astype(np.uint8))
    ds.PerFrameFunctionalGroupsSequence = per_frame
    ds.NumberOfFrames = len(frames)
    stack = np.stack(pixels) if pixels else np.zeros((0, nj, ni), np.uint8)
    ds.PixelData = stack.tobytes() if seg_type == "FRACTIONAL" else pack_bits(stack)
    return ds


def write_seg(path, ds):
    ds.save_as(str(path), enforce_file_format=True)
    return str(path)


def import_seg(openvdb, seg, scan, out):
    return label_io.import_label_map(openvdb, seg, scan, str(out))


# ---------------------------------------------------------------- reading

def test_a_seg_lands_on_the_scan_voxels_with_its_names_and_colours(tmp_path, openvdb, scan_vdb):
    masks = segment_masks()
    seg = write_seg(tmp_path / "organs.dcm", seg_dataset(masks))
    assert detect.detect_format(seg) == detect.DICOM and dicom_seg.is_segmentation(seg)
    result = import_seg(openvdb, seg, scan_vdb, label_io.label_map_path(scan_vdb, seg))
    assert os.path.basename(result.vdb_path) == "head_labelmap_organs.vdb"
    data = truth(masks)
    assert_lands(openvdb, result, scan_vdb, data, AFFINE)
    assert sorted(result.shape) == [7, 10, 12]      # no frame on slice 0: the lattice starts at slice 1
    red = dicom_seg.dicom_lab_to_rgb(RED_LAB)
    assert [(lb.index, lb.value, lb.name) for lb in result.labels] == [(1, 1, "liver"), (2, 2, "spleen"),
                                                                       (3, 4, "left kidney")]
    assert [lb.color for lb in result.labels] == [red, colour_tables.palette_colour(2),
                                                  dicom_seg.dicom_lab_to_rgb(GREY_LAB)]
    assert result.names_from == "the DICOM SEG header"
    overlap = sum(int(m.sum()) for m in masks.values()) - int(np.count_nonzero(data))   # claims beyond the first
    assert overlap > 0 and result.warnings == [f"organs.dcm: segments overlap in {overlap} voxels; each holds "
                                               "the later segment's label"]
    table = label_io.read_table(openvdb, result.vdb_path)
    assert [(t["value"], t["name"]) for t in table] == [(1, "liver"), (2, "spleen"), (4, "left kidney")]


def test_frame_order_does_not_matter_and_fractional_frames_are_thresholded(tmp_path, openvdb, scan_vdb):
    masks = segment_masks()
    a = dicom_seg.read(write_seg(tmp_path / "a.dcm", seg_dataset(masks, seed=1)))
    b = dicom_seg.read(write_seg(tmp_path / "b.dcm", seg_dataset(masks, seed=2)))
    c = dicom_seg.read(write_seg(tmp_path / "c.dcm", seg_dataset(masks, seed=3, seg_type="FRACTIONAL")))
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.indices, c.indices)
    np.testing.assert_allclose(a.index_to_patient, shifted((0, 0, 1)), atol=1e-9)
    assert a.voxels == [int(np.count_nonzero(truth(masks) == v)) for v in (1, 2, 4)]
    result = import_seg(openvdb, str(tmp_path / "c.dcm"), scan_vdb, tmp_path / "c.vdb")
    assert_lands(openvdb, result, scan_vdb, truth(masks), AFFINE)


@pytest.mark.parametrize("syntax", ["RLE Lossless", "Deflated"])
def test_rle_and_deflated_segs_read_as_the_plain_one(tmp_path, syntax):
    masks = segment_masks()
    plain = dicom_seg.read(write_seg(tmp_path / "plain.dcm", seg_dataset(masks)))
    if syntax == "RLE Lossless":         # pydicom encodes 8-bit frames: a FRACTIONAL SEG
        ds = seg_dataset(masks, seg_type="FRACTIONAL")
        ds.compress(RLELossless)
    else:
        ds = seg_dataset(masks)
        ds.file_meta.TransferSyntaxUID = DeflatedExplicitVRLittleEndian
    packed = dicom_seg.read(write_seg(tmp_path / "packed.dcm", ds))
    np.testing.assert_array_equal(packed.indices, plain.indices)
    np.testing.assert_array_equal(packed.index_to_patient, plain.index_to_patient)


def test_a_colour_table_given_names_the_segments_instead_of_the_header(tmp_path, openvdb, scan_vdb):
    (tmp_path / "names.ctbl").write_text("1 hepar 255 0 0 255\n4 ren 0 0 255 128\n")
    seg = write_seg(tmp_path / "organs.dcm", seg_dataset(segment_masks()))
    result = label_io.import_label_map(openvdb, seg, scan_vdb, str(tmp_path / "t.vdb"), str(tmp_path / "names.ctbl"))
    assert [(lb.value, lb.name, lb.color) for lb in result.labels] == [
        (1, "hepar", (1.0, 0.0, 0.0)), (2, "Label 2", colour_tables.palette_colour(2)), (4, "ren", (0.0, 0.0, 1.0))]
    assert result.names_from == "the Slicer colour table names.ctbl"


def test_the_cielab_conversion_matches_known_colours():
    np.testing.assert_allclose(dicom_seg.dicom_lab_to_rgb(RED_LAB), (1.0, 0.0, 0.0), atol=2e-3)
    np.testing.assert_allclose(dicom_seg.dicom_lab_to_rgb(GREY_LAB), (119 / 255,) * 3, atol=2e-3)
    np.testing.assert_allclose(dicom_seg.dicom_lab_to_rgb((65535, 32896, 32896)), (1.0, 1.0, 1.0), atol=2e-3)
    np.testing.assert_allclose(dicom_seg.dicom_lab_to_rgb((0, 32896, 32896)), (0.0, 0.0, 0.0), atol=1e-9)
    # sRGB blue (0, 0, 1): CIELab (32.30, 79.19, -107.86) under D65
    blue = (round(32.30 * 655.35), round((79.19 + 128) * 257), round((-107.86 + 128) * 257))
    np.testing.assert_allclose(dicom_seg.dicom_lab_to_rgb(blue), (0.0, 0.0, 1.0), atol=3e-3)


def test_a_seg_pairs_with_a_dicom_scan_of_the_same_geometry(tmp_path, openvdb):
    """The scan read by the DICOM reader from a series of the same planes, written as an import writes it."""
    values = np.random.default_rng(5).normal(0, 100, SHAPE)
    write_dicom_series(str(tmp_path / "ct"), values, AFFINE)
    scan = detect.read_scan(str(tmp_path / "ct"))
    scan_path = str(tmp_path / "ct.vdb")
    vdb.write_scan(openvdb, scan_path, scan, "ct")
    masks = segment_masks()
    seg = write_seg(tmp_path / "seg.dcm", seg_dataset(masks))
    result = import_seg(openvdb, seg, scan_path, tmp_path / "labels.vdb")
    assert_lands(openvdb, result, scan_path, truth(masks), AFFINE)


def test_a_sparse_seg_takes_its_slice_spacing_from_the_header_where_the_gaps_are_multiples(tmp_path, openvdb,
                                                                                          scan_vdb):
    masks = {2: segment_masks()[2]}         # frames on slices 2 and 5 only: 7.5 mm apart
    ds = seg_dataset(masks, segments=SEGMENTS[1:2], empty_frames=())
    result = import_seg(openvdb, write_seg(tmp_path / "sparse.dcm", ds), scan_vdb, tmp_path / "sparse.vdb")
    assert sorted(result.shape) == [4, 10, 12]      # slices 2 to 5, 2.5 mm apart (SpacingBetweenSlices)
    assert_lands(openvdb, result, scan_vdb, truth(masks), AFFINE)
    measures = ds.SharedFunctionalGroupsSequence[0].PixelMeasuresSequence[0]
    del measures.SpacingBetweenSlices, measures.SliceThickness      # the positions alone: 7.5 mm slices
    seg = write_seg(tmp_path / "alone.dcm", ds)
    np.testing.assert_allclose(np.linalg.norm(dicom_seg.read(seg).index_to_patient[:3, 2]), 7.5)
    with pytest.raises(ScanImportError, match="^alone.dcm does not fit head.vdb: its voxels are 0.8 x 0.9 x 7.5 mm"):
        import_seg(openvdb, seg, scan_vdb, tmp_path / "alone.vdb")


def test_positions_rounded_apart_per_segment_still_share_their_slices(tmp_path, openvdb, scan_vdb):
    """A writer that rounds each segment's positions on its own: segment 4's frames 0.02 mm higher."""
    masks = segment_masks()
    ds = seg_dataset(masks)
    for item in ds.PerFrameFunctionalGroupsSequence:
        if item.SegmentIdentificationSequence[0].ReferencedSegmentNumber == 4:
            position = item.PlanePositionSequence[0]
            position.ImagePositionPatient = [float(v) + d for v, d in zip(position.ImagePositionPatient, (0, 0, 0.02))]
    result = import_seg(openvdb, write_seg(tmp_path / "rounded.dcm", ds), scan_vdb, tmp_path / "rounded.vdb")
    assert sorted(result.shape) == [7, 10, 12]
    assert_lands(openvdb, result, scan_vdb, truth(masks), AFFINE)


def test_a_seg_of_another_grid_is_refused_with_the_geometry_message(tmp_path, openvdb, scan_vdb):
    seg = write_seg(tmp_path / "seg.dcm", seg_dataset(segment_masks(), affine=shifted((0.5, 0, 0))))
    before = listing(tmp_path)
    with pytest.raises(ScanImportError) as info:
        import_seg(openvdb, seg, scan_vdb, tmp_path / "out" / "labels.vdb")
    assert str(info.value) == ("seg.dcm does not fit head.vdb: its voxels lie 0.5 x 0 x 0 voxels off the scan's "
                               "(more than 0.01 of a voxel): it was made on another grid")
    assert listing(tmp_path) == before and listing(os.path.dirname(scan_vdb)) == ["head.vdb"]


def test_a_dicom_image_that_is_no_seg_is_still_refused(tmp_path, openvdb, scan_vdb):
    write_dicom_series(str(tmp_path / "ct"), np.zeros(SHAPE), AFFINE)
    one = os.path.join(tmp_path / "ct", sorted(os.listdir(tmp_path / "ct"))[0])
    assert not dicom_seg.is_segmentation(one)
    with pytest.raises(ScanImportError, match=r"label maps are imported from NIfTI, NRRD \(including Slicer's "
                                              r"\.seg\.nrrd\), MetaImage and DICOM SEG files, not DICOM images$"):
        import_seg(openvdb, one, scan_vdb, tmp_path / "x.vdb")


# ---------------------------------------------------------------- hostile SEG files

def drop_positions(ds):
    del ds.PerFrameFunctionalGroupsSequence[3].PlanePositionSequence


def tilt_one_frame(ds):
    orient = Dataset()
    orient.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    ds.PerFrameFunctionalGroupsSequence[2].PlaneOrientationSequence = [orient]


def no_frames(ds):
    ds.PerFrameFunctionalGroupsSequence = []
    ds.NumberOfFrames = 0
    del ds.PixelData


def absurd_frames(ds):
    ds.NumberOfFrames = 2 ** 31 - 1


def absurd_size(ds):
    ds.Rows = ds.Columns = 65535


def unknown_segment(ds):
    ds.PerFrameFunctionalGroupsSequence[0].SegmentIdentificationSequence[0].ReferencedSegmentNumber = 9


def uneven_gap(ds):
    position = ds.PerFrameFunctionalGroupsSequence[1].PlanePositionSequence[0]
    position.ImagePositionPatient = [float(x) + 0.4 * 2.5 * z for x, z in zip(position.ImagePositionPatient, (0, 0, 1))]


def labelmap_type(ds):
    ds.SegmentationType = "LABELMAP"


HOSTILE = [
    ("no frames", no_frames, None, "holds no frames"),
    ("frame without a position", drop_positions, None,
     "frame 4 of 14 has no ImagePositionPatient (PlanePositionSequence): its slice cannot be placed"),
    ("orientation differs", tilt_one_frame, None, "its frames lie in different planes: frame 3 has "
                                                  "ImageOrientationPatient [1, 0, 0, 0, 0, 1]"),
    ("absurd frame count", absurd_frames, None, "the file is truncated or corrupt: its Rows 10 x Columns 12 x "
                                                "NumberOfFrames 2147483647 at 1 bits need"),
    ("absurd frame size", absurd_size, None, "the file is truncated or corrupt: its Rows 65535 x Columns 65535 x "
                                             "NumberOfFrames 14 at 1 bits need"),
    ("truncated pixel data", None, -6, "the file is truncated or corrupt: its Rows 10 x Columns 12 x "
                                       "NumberOfFrames 14 at 1 bits need 210 bytes"),
    ("unknown segment", unknown_segment, None, "which its SegmentSequence does not define"),
    ("uneven gap", uneven_gap, None, "its frame positions are not on one lattice: the gaps between them along "
                                     "the slice normal (1 mm the smallest, "),
    ("LABELMAP", labelmap_type, None, "is a LABELMAP segmentation, which is not read yet"),
]


@pytest.mark.parametrize("case, spoil, cut, message", HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_seg_files_are_refused_in_one_line(tmp_path, openvdb, scan_vdb, case, spoil, cut, message):
    ds = seg_dataset(segment_masks())
    assert ds.NumberOfFrames == 14
    if spoil:
        spoil(ds)
    seg = write_seg(tmp_path / "bad.dcm", ds)
    if cut:
        with open(seg, "r+b") as f:
            f.truncate(os.path.getsize(seg) + cut)
    before = listing(tmp_path)
    with pytest.raises(ScanImportError) as info:
        import_seg(openvdb, seg, scan_vdb, tmp_path / "out" / "labels.vdb")
    text = str(info.value)
    assert text.startswith("bad.dcm: ") and message in text, text
    assert "\n" not in text and len(text) < 300
    assert listing(tmp_path) == before and listing(os.path.dirname(scan_vdb)) == ["head.vdb"]


def test_a_lattice_beyond_the_memory_limit_is_refused_before_allocating(tmp_path, openvdb, scan_vdb, monkeypatch):
    masks = segment_masks()
    seg = write_seg(tmp_path / "big.dcm", seg_dataset(masks))
    monkeypatch.setattr(references, "available_memory", lambda: 4096)
    with pytest.raises(ScanImportError, match=r"^big\.dcm: a 12 x 10 x 7 volume needs about .* of memory to "
                                              r"import, only 4 kiB is available"):
        import_seg(openvdb, seg, scan_vdb, tmp_path / "labels.vdb")
    assert not (tmp_path / "labels.vdb").exists()


# ---------------------------------------------------------------- the command line

def test_cli_imports_a_seg_beside_the_scan(addon, capsys, tmp_path, openvdb, scan_vdb):
    masks = segment_masks()
    seg = write_seg(tmp_path / "organs.dcm", seg_dataset(masks))
    code, out, err = run_main(capsys, "import", seg, "--labels-for", scan_vdb)
    assert code == 0, err
    written = os.path.join(os.path.dirname(scan_vdb), "head_labelmap_organs.vdb")
    assert out == (f"mida_paint: wrote {written} (label map for head.vdb: 3 labels named from the DICOM SEG "
                   "header: liver, spleen, left kidney)\n")
    assert "mida_paint: 100%" in err.splitlines() and err.splitlines()[-1].startswith(
        "mida_paint: warning: organs.dcm: segments overlap in ")
    assert [t["value"] for t in label_io.read_table(openvdb, written)] == [1, 2, 4]


def test_cli_refuses_a_hostile_seg_in_one_line(addon, capsys, tmp_path, scan_vdb):
    ds = seg_dataset(segment_masks())
    unknown_segment(ds)
    seg = write_seg(tmp_path / "bad.dcm", ds)
    before = listing(tmp_path)
    code, out, err = run_main(capsys, "import", seg, "--labels-for", scan_vdb)
    lines = [line for line in err.splitlines() if line.startswith("mida_paint: error")]
    assert code == 1 and len(lines) == 1 and "Traceback" not in err
    assert lines[0] == ("mida_paint: error: bad.dcm: frame 1 of 14 belongs to segment 9, which its SegmentSequence "
                        "does not define")
    assert listing(tmp_path) == before and listing(os.path.dirname(scan_vdb)) == ["head.vdb"]


def test_the_operator_imports_a_seg_onto_the_active_scan(empty_scene, tmp_path, scan_vdb):
    """File > Import > MIDA Label Map with a DICOM SEG: the segments become the active scan's labels
    with the header's names and colours, each on its voxels (the map .vdb beside the scan)."""
    import bpy
    import helpers
    masks = segment_masks()
    seg = write_seg(tmp_path / "organs.dcm", seg_dataset(masks))
    obj = helpers.add_volume(scan_vdb, "Head")
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mida.import_label_map(filepath=seg) == {'FINISHED'}
    labels = obj.data.mida.labels
    data = truth(masks)
    assert [(lb.name, lb.map_value, lb.voxel_count) for lb in labels] == [
        ("liver", 1, int((data == 1).sum())), ("spleen", 2, int((data == 2).sum())),
        ("left kidney", 3, int((data == 4).sum()))]
    assert tuple(labels[0].color) == pytest.approx(dicom_seg.dicom_lab_to_rgb(RED_LAB))
    assert all(os.path.basename(lb.filepath) == "head_labelmap_organs.vdb" for lb in labels)
