"""Hostile input for the stream readers (NRRD, MetaImage, raw, TIFF), run through
volume.importing.ImportJob as an import would be.

Every case starts from a small file written by the real library (pynrrd's nrrd.write,
tifffile.imwrite; MetaImage headers written by hand per the ITK spec, as
test_import_formats does) and corrupts it by code: traversal paths, symlinks, fifos,
devices, truncations, trailing bytes, bit flips, huge sizes and skips, degenerate
geometry, header values carrying a patient name. Each case asserts the class of
outcome (refused with a message holding key words, or imported with a named warning),
that the message is one line and quotes nothing of the header (a fake PatientName
marker is in every header), that no file outside the scan's folder was opened (every
open() and os.open() is recorded) and that nothing is left in the output folder.
"""

import builtins
import gc
from dataclasses import dataclass, field
import gzip
import io
import os
import sys
import time
import zlib

import nrrd as pynrrd
import numpy as np
import pytest
import tifffile

import helpers
from test_import_formats import file_order, mha_header

from mida_paint.volume import importing
from mida_paint.volume.importers import (ImportCancelled, RawLayout, ReadOptions, detect, metaimage, raw,
                                         references, tiff)
from mida_paint.volume.importers import nrrd as nrrd_reader

SECRET = "Jane^Doe-4711"                # the fake patient name every header carries
SHAPE = (8, 8, 8)
CASES = {}


def case(fmt):
    def register(build):
        CASES[f"{fmt}-{build.__name__}"] = build
        return build
    return register


@dataclass
class Case:
    source: object
    refused: tuple = ()             # key words of the one-line refusal; () = must import
    warned: tuple = ()              # key words of one of the import's warnings
    options: ReadOptions = field(default_factory=ReadOptions)
    fmt: str = None
    reads_outside: bool = False     # allow_external_files cases that must read the outside file
    check: object = None            # check(result, env) for an import
    fast: bool = False              # must be decided in well under a second (no skip, no allocation)
    memory: int = None              # bytes available (references.available_memory) for this case;
                                    # then the output must never be allocated


class Env:
    def __init__(self, tmp_path):
        self.scan = tmp_path / "scan"
        self.out = tmp_path / "out"
        self.outside = tmp_path / "outside"
        for folder in (self.scan, self.out, self.outside):
            folder.mkdir()
        self.data = np.random.default_rng(5).integers(-1000, 3000, SHAPE).astype(np.int16)
        self.raw_bytes = file_order(self.data, "<i2")
        # the sentinel holds voxels that would import: a reader that followed a reference to it succeeds
        self.sentinel = self.outside / "sentinel.raw"
        self.sentinel.write_bytes(self.raw_bytes)
        half = len(self.raw_bytes) // 2
        (self.outside / "sent1.raw").write_bytes(self.raw_bytes[:half])
        (self.outside / "sent2.raw").write_bytes(self.raw_bytes[half:])
        tifffile.imwrite(str(self.outside / "slice_3.tif"), self.data[0])


# ---------------------------------------------------------------- file builders

def flip(data, start, stop, mask=0x5A):
    data = bytearray(data)
    data[start:stop] = bytes(b ^ mask for b in data[start:stop])
    return bytes(data)


def nrrd_file(env, name="x.nhdr", encoding="raw", data=None, **header):
    path = env.scan / name
    header = {"encoding": encoding, **header}
    pynrrd.write(str(path), env.data if data is None else data, header,
                 detached_header=name.endswith(".nhdr"))
    return set_fields(path, PatientName=SECRET)


def set_fields(path, **fields):
    """Rewrite NRRD header lines (key 'data_file' -> 'data file'); None removes a field.
    Non-spec keys (PatientName) become key-value pairs ('key:=value')."""
    blob = path.read_bytes()
    end = blob.find(b"\n\n")
    head, body = (blob, b"") if end < 0 else (blob[:end + 1], blob[end + 1:])
    lines = head.decode("latin-1").splitlines()
    for key, value in fields.items():
        spec = key.replace("_", " ")
        sep = ":=" if key[0].isupper() else ": "
        lines = [ln for ln in lines if not ln.startswith((f"{spec}:", f"{key}:="))]
        if value is not None:
            lines.insert(1, f"{key if sep == ':=' else spec}{sep}{value}")
    path.write_bytes("\n".join(lines).encode("latin-1") + b"\n" + body)
    return path


def mha_file(env, name="x.mha", payload=None, sizes=SHAPE, data_file="LOCAL", **fields):
    path = env.scan / name
    head = mha_header(sizes, data_file=data_file, PatientName=SECRET, **fields)
    path.write_bytes(head + (env.raw_bytes if payload is None else payload))
    return path


def raw_options(shape=SHAPE, **layout):
    return ReadOptions(raw=RawLayout(shape=shape, dtype=layout.pop("dtype", "int16"), **layout))


def raw_file(env, payload=None, name="x.raw"):
    path = env.scan / name
    path.write_bytes(env.raw_bytes if payload is None else payload)
    return path


def tiff_stack(env, name="x.tif", data=None, **kwargs):
    path = env.scan / name
    kwargs.setdefault("description", f"PatientName={SECRET}")
    tifffile.imwrite(str(path), env.data if data is None else data, **kwargs)
    return path


def tiff_folder(env, count=4):
    for k in range(count):
        tifffile.imwrite(str(env.scan / f"slice_{k + 1}.tif"), env.data[k], description=f"PatientName={SECRET}")
    return env.scan


def same_voxels(result, env, spec):
    """The import's range and the reader's voxels are the data written."""
    assert result.value_range == (float(env.data.min()), float(env.data.max()))
    scan = detect.read_scan(str(spec.source), spec.options, fmt=spec.fmt)
    np.testing.assert_array_equal(scan.values, env.data)


# ---------------------------------------------------------------- NRRD

@case("nrrd")
def absolute_data_file(env):
    """NRRD 'data file: /abs/path' outside the folder: refused, naming header and path"""
    return Case(set_fields(nrrd_file(env), data_file=str(env.sentinel)),
                refused=("x.nhdr", "refusing to read", "sentinel.raw", "own folder"))


@case("nrrd")
def climbing_data_file(env):
    """NRRD 'data file: ../outside/sentinel.raw': refused"""
    return Case(set_fields(nrrd_file(env), data_file="../outside/sentinel.raw"),
                refused=("x.nhdr", "refusing to read", "../outside/sentinel.raw"))


@case("nrrd")
def symlink_data_file(env):
    """NRRD data file that is a symlink in the folder pointing out of it: refused"""
    (env.scan / "link.raw").symlink_to(env.sentinel)
    return Case(set_fields(nrrd_file(env), data_file="link.raw"), refused=("refusing to read", "link.raw"))


@case("nrrd")
def list_of_absolute_paths(env):
    """NRRD 'data file: LIST' naming an absolute path: refused"""
    path = set_fields(nrrd_file(env), data_file=None)
    path.write_text(path.read_text().rstrip("\n") + f"\ndata file: LIST\n{env.sentinel}\n")
    return Case(path, refused=("x.nhdr", "refusing to read", "sentinel.raw"))


@case("nrrd")
def climbing_pattern(env):
    """NRRD 'data file: ../outside/sent%d.raw 1 2 1': refused"""
    return Case(set_fields(nrrd_file(env), data_file="../outside/sent%d.raw 1 2 1"),
                refused=("refusing to read", "sent1.raw"))


@case("nrrd")
def fifo_data_file(env):
    """NRRD data file that is a fifo: refused at once (no blocking open)"""
    os.mkfifo(env.scan / "pipe.raw")
    return Case(set_fields(nrrd_file(env), data_file="pipe.raw"), refused=("pipe.raw", "not a regular file"),
                fast=True)


@case("nrrd")
def proc_file_even_when_allowed(env):
    """NRRD 'data file: /proc/self/environ' with external files allowed: refused (not a regular file)"""
    return Case(set_fields(nrrd_file(env), data_file="/proc/self/environ"),
                options=ReadOptions(allow_external_files=True), refused=("/proc/self/environ", "not a regular file"))


@case("nrrd")
def device_even_when_allowed(env):
    """NRRD 'data file: /dev/zero' with external files allowed: refused"""
    return Case(set_fields(nrrd_file(env), data_file="/dev/zero"),
                options=ReadOptions(allow_external_files=True), refused=("/dev/zero", "not a regular file"))


@case("nrrd")
def absolute_path_allowed(env):
    """NRRD absolute data file with external files allowed: imported, the file's voxels"""
    return Case(set_fields(nrrd_file(env), data_file=str(env.sentinel)),
                options=ReadOptions(allow_external_files=True), reads_outside=True, check=same_voxels)


@case("nrrd")
def data_file_too_short(env):
    """NRRD detached raw data 10 bytes short of 'sizes': refused with the byte counts"""
    path = nrrd_file(env)
    (env.scan / "x.raw").write_bytes(env.raw_bytes[:-10])
    return Case(path, refused=("x.raw is truncated", "1024 bytes", "1014"), fast=True)


@case("nrrd")
def attached_data_too_long(env):
    """NRRD attached raw data with 7 bytes more than 'sizes' (no 'byte skip: -1'): refused"""
    path = nrrd_file(env, "x.nrrd")
    path.write_bytes(path.read_bytes() + b"\x01" * 7)
    return Case(path, refused=("x.nrrd is too long", "7 bytes follow", "1024 bytes"), fast=True)


@case("nrrd")
def byte_skip_minus_one(env):
    """NRRD 'byte skip: -1' with junk before the voxels: imported, the last bytes are the voxels"""
    path = set_fields(nrrd_file(env), byte_skip=-1)
    (env.scan / "x.raw").write_bytes(b"junk" * 5 + env.raw_bytes)
    return Case(path, check=same_voxels)


@case("nrrd")
def gzip_cut(env):
    """NRRD gzip data cut in half: refused as truncated"""
    path = nrrd_file(env, encoding="gzip")
    packed = env.scan / "x.raw.gz"
    packed.write_bytes(packed.read_bytes()[:os.path.getsize(packed) // 2])
    return Case(path, refused=("x.raw.gz is truncated",))


@case("nrrd")
def gzip_trailing_garbage(env):
    """NRRD gzip data followed by 8 bytes of garbage: refused"""
    path = nrrd_file(env, encoding="gzip")
    packed = env.scan / "x.raw.gz"
    packed.write_bytes(packed.read_bytes() + b"garbage!")
    return Case(path, refused=("x.raw.gz", "8 bytes follow the end of the compressed voxel data"))


@case("nrrd")
def gzip_more_than_sizes(env):
    """NRRD gzip data decoding to twice what 'sizes' give: refused"""
    path = set_fields(nrrd_file(env, encoding="gzip"), sizes="8 8 4")
    return Case(path, refused=("x.raw.gz", "holds more than the 512 bytes"))


@case("nrrd")
def gzip_bit_flips(env):
    """NRRD gzip data with flipped bytes: refused as corrupt"""
    path = nrrd_file(env, encoding="gzip")
    packed = env.scan / "x.raw.gz"
    blob = packed.read_bytes()
    packed.write_bytes(flip(blob, 30, 60))
    return Case(path, refused=("x.raw.gz", "corrupt"))


@case("nrrd")
def huge_line_skip(env):
    """NRRD 'line skip: 1000000000000': refused at once, not days of reading"""
    return Case(set_fields(nrrd_file(env), line_skip=1000000000000),
                refused=("line skip", "1000000000000 lines", "passes the end"), fast=True)


@case("nrrd")
def huge_byte_skip(env):
    """NRRD 'byte skip: 10^15': refused at once as a skip past the end of the file (not as truncated)"""
    return Case(set_fields(nrrd_file(env), byte_skip=10 ** 15),
                refused=("data file x.raw: the header's byte skip (1000000000000000 bytes) passes the end of the "
                         "file", "the file has 1024 bytes", "check 'byte skip'"), fast=True)


@case("nrrd")
def byte_skip_into_the_voxels(env):
    """NRRD 'byte skip: 10' on a data file of exactly the voxels: refused as short, naming the skip"""
    return Case(set_fields(nrrd_file(env), byte_skip=10),
                refused=("x.raw is truncated", "after byte 10 (the header's byte skip of 10 included)",
                         "holds only 1014"), fast=True)


@case("nrrd")
def gzip_byte_skip_past_the_data(env):
    """NRRD gzip data with a byte skip larger than what they decode to: refused as a skip past the data"""
    path = set_fields(nrrd_file(env, encoding="gzip"), byte_skip=5000)
    return Case(path, refused=("the header's byte skip (5000 bytes) passes the end of the decoded data",
                               "holds only 1024 bytes"))


@case("nrrd")
def vector_axis(env):
    """NRRD with a 'vector' axis of 3 components (a displacement field): refused, saying what to do
    (component 0 alone was imported without a word)"""
    field = np.stack([env.data, -env.data, env.data // 2])
    directions = [[np.nan] * 3, [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]
    path = nrrd_file(env, "v.nrrd", data=field, kinds=["vector", "space", "space", "space"],
                     **{"space": "left-posterior-superior", "space directions": directions})
    return Case(path, refused=("v.nrrd: axis 0 is a 'vector' axis", "3 components", "one value per voxel",
                               "save one component or the magnitude"), fast=True)


@case("nrrd")
def covariant_vector_axis_last(env):
    """NRRD whose slowest axis is a 'covariant-vector' of 2 components: refused the same way"""
    field = np.stack([env.data, env.data], axis=-1)
    path = nrrd_file(env, "c.nrrd", data=field, kinds=["space", "space", "space", "covariant-vector"])
    return Case(path, refused=("c.nrrd: axis 3 is a 'covariant-vector' axis", "2 components"), fast=True)


@case("nrrd")
def space_directions_1e308(env):
    """NRRD space directions of 1e308: refused with the numbers"""
    return Case(set_fields(nrrd_file(env), space="left-posterior-superior",
                           space_directions="(1e308,0,0) (0,1e308,0) (0,0,1)"),
                refused=("space directions", "axis i", "1e+308", "voxel size"))


@case("nrrd")
def space_directions_nan(env):
    """NRRD space direction (nan,0,0): refused (not taken as a non-spatial axis)"""
    return Case(set_fields(nrrd_file(env), space="LPS", space_directions="(nan,0,0) (0,1,0) (0,0,1)"),
                refused=("space directions", "axis 0", "not finite"))


@case("nrrd")
def space_direction_zero(env):
    """NRRD space direction (0,0,0): refused with the vector"""
    return Case(set_fields(nrrd_file(env), space="LPS", space_directions="(0,0,0) (0,1,0) (0,0,1)"),
                refused=("space directions", "axis i", "(0, 0, 0)"))


@case("nrrd")
def sheared_directions(env):
    """NRRD space directions with a 45-degree shear: refused with the angle"""
    return Case(set_fields(nrrd_file(env), space="LPS",
                           space_directions="(1,0,0) (0.70710678,0.70710678,0) (0,0,1)"),
                refused=("axes i and j are 45.00 degrees apart", "sheared"))


@case("nrrd")
def negative_spacing(env):
    """NRRD 'spacings: -0.5 1 2': imported mirrored along i, with a warning saying so"""
    def mirrored(result, env, spec):
        np.testing.assert_allclose(np.diag(result.index_to_patient)[:3], (-0.5, 1.0, 2.0))
        np.testing.assert_allclose(result.spacing, (0.5, 1.0, 2.0))
    return Case(set_fields(nrrd_file(env), spacings="-0.5 1 2"), warned=("'spacings' is negative along i",
                                                                          "mirrored"), check=mirrored)


@case("nrrd")
def huge_sizes(env):
    """NRRD 'sizes: 65535 65535 65535' on a 1 kB file: refused from the header, with the figure"""
    return Case(set_fields(nrrd_file(env), sizes="65535 65535 65535"),
                refused=("65535 x 65535 x 65535", "GiB", "available"), fast=True, memory=64 << 20)


@case("nrrd")
def flipped_bit_in_sizes(env):
    """NRRD header with a flipped bit in 'sizes': refused naming the field, no header text"""
    path = nrrd_file(env)
    blob = path.read_bytes()
    at = blob.index(b"sizes: 8 8 8") + 9
    path.write_bytes(flip(blob, at, at + 1, 0x80))
    return Case(path, refused=("x.nhdr", "'sizes' field cannot be parsed"), fast=True)


@case("nrrd")
def patient_name_as_type(env):
    """NRRD 'type' holding the patient name: refused without quoting it"""
    return Case(set_fields(nrrd_file(env), type=SECRET), refused=("'type' field", "no voxel type"), fast=True)


@case("nrrd")
def giant_pattern_width(env):
    """NRRD pattern 'x%999999999d.raw 1 2 1' (a 1 GB name): refused"""
    return Case(set_fields(nrrd_file(env), data_file="x%999999999d.raw 1 2 1"),
                refused=("pattern", "one %d"), fast=True)


@case("nrrd")
def giant_pattern_count(env):
    """NRRD pattern naming 10^12 files: refused before making the names"""
    return Case(set_fields(nrrd_file(env), data_file="x%d.raw 1 999999999999 1"),
                refused=("999999999999 files",), fast=True)


@case("nrrd")
def binary_garbage_header(env):
    """NRRD magic followed by binary garbage holding the patient name: refused, nothing quoted"""
    path = env.scan / "x.nrrd"
    path.write_bytes(b"NRRD0004\n" + f"{SECRET}: \x00\xff\x13".encode("latin-1") + bytes(range(256)) + b"\n\n")
    return Case(path, refused=("x.nrrd", "NRRD header"), fast=True)


# ---------------------------------------------------------------- MetaImage

@case("mha")
def absolute_element_data_file(env):
    """MetaImage 'ElementDataFile = /abs/path': refused, naming header and path"""
    return Case(mha_file(env, "x.mhd", b"", data_file=str(env.sentinel)),
                refused=("x.mhd", "refusing to read", "sentinel.raw", "own folder"))


@case("mha")
def climbing_element_data_file(env):
    """MetaImage 'ElementDataFile = ../outside/sentinel.raw': refused"""
    return Case(mha_file(env, "x.mhd", b"", data_file="../outside/sentinel.raw"),
                refused=("x.mhd", "refusing to read", "../outside/sentinel.raw"))


@case("mha")
def climbing_list(env):
    """MetaImage 'ElementDataFile = LIST' naming ../outside/sentinel.raw: refused"""
    return Case(mha_file(env, "x.mhd", b"../outside/sentinel.raw\n", data_file="LIST"),
                refused=("x.mhd", "refusing to read"))


@case("mha")
def climbing_pattern(env):
    """MetaImage 'ElementDataFile = ../outside/sent%d.raw 1 2 1': refused"""
    return Case(mha_file(env, "x.mhd", b"", data_file="../outside/sent%d.raw 1 2 1"),
                refused=("x.mhd", "refusing to read", "sent1.raw"))


@case("mha")
def symlink_element_data_file(env):
    """MetaImage data file that is a symlink out of the folder: refused"""
    (env.scan / "link.raw").symlink_to(env.sentinel)
    return Case(mha_file(env, "x.mhd", b"", data_file="link.raw"), refused=("refusing to read", "link.raw"))


@case("mha")
def fifo_element_data_file(env):
    """MetaImage data file that is a fifo: refused at once"""
    os.mkfifo(env.scan / "pipe.raw")
    return Case(mha_file(env, "x.mhd", b"", data_file="pipe.raw"), refused=("not a regular file",), fast=True)


@case("mha")
def dimsize_smaller_than_data(env):
    """MetaImage DimSize 8 8 4 before 8 8 8 voxels of LOCAL data: refused as too long"""
    return Case(mha_file(env, sizes=(8, 8, 4)), refused=("x.mha is too long", "512 bytes follow"), fast=True)


@case("mha")
def dimsize_larger_than_data(env):
    """MetaImage DimSize 8 8 9 over 8 8 8 voxels: refused as truncated with the counts"""
    return Case(mha_file(env, sizes=(8, 8, 9)), refused=("x.mha is truncated", "1152 bytes", "1024"), fast=True)


@case("mha")
def header_size_minus_one(env):
    """MetaImage 'HeaderSize = -1' with junk before the voxels: imported from the file's last bytes"""
    (env.scan / "x.raw").write_bytes(b"\x7f" * 100 + env.raw_bytes)
    return Case(mha_file(env, "x.mhd", b"", data_file="x.raw", HeaderSize=-1), check=same_voxels)


@case("mha")
def huge_header_size(env):
    """MetaImage 'HeaderSize = 10^15': refused as truncated at once"""
    raw_file(env)
    return Case(mha_file(env, "x.mhd", b"", data_file="x.raw", HeaderSize=10 ** 15),
                refused=("data file x.raw is truncated",), fast=True)


@case("mha")
def compressed_cut(env):
    """MetaImage compressed data cut short: refused as truncated"""
    packed = zlib.compress(env.raw_bytes)
    return Case(mha_file(env, payload=packed[:len(packed) - 20], CompressedData="True"),
                refused=("x.mha is truncated",))


@case("mha")
def compressed_trailing_garbage(env):
    """MetaImage compressed data followed by garbage: refused"""
    return Case(mha_file(env, payload=zlib.compress(env.raw_bytes) + b"tail", CompressedData="True"),
                refused=("4 bytes follow the end of the compressed voxel data",))


@case("mha")
def compressed_more_than_dimsize(env):
    """MetaImage compressed data decoding past DimSize: refused"""
    return Case(mha_file(env, sizes=(8, 8, 2), payload=zlib.compress(env.raw_bytes), CompressedData="True"),
                refused=("holds more than the 256 bytes",))


@case("mha")
def zero_spacing(env):
    """MetaImage 'ElementSpacing = 1 0 1': refused with the vector"""
    return Case(mha_file(env, ElementSpacing="1 0 1"), refused=("axis j", "(0, 0, 0)", "above 0"), fast=True)


@case("mha")
def nan_spacing(env):
    """MetaImage 'ElementSpacing = 1 nan 1': refused"""
    return Case(mha_file(env, ElementSpacing="1 nan 1"), refused=("axis j", "nan", "finite"), fast=True)


@case("mha")
def huge_spacing(env):
    """MetaImage 'ElementSpacing = 1e308 1 1': refused with the number"""
    return Case(mha_file(env, ElementSpacing="1e308 1 1"), refused=("axis i", "1e+308"), fast=True)


@case("mha")
def negative_spacing(env):
    """MetaImage 'ElementSpacing = 1 -2 1': imported mirrored along j, with a warning"""
    def mirrored(result, env, spec):
        assert result.index_to_patient[1, 1] == -2.0 and result.spacing[1] == 2.0
    return Case(mha_file(env, ElementSpacing="1 -2 1"),
                warned=("ElementSpacing is negative along j", "mirrored"), check=mirrored)


@case("mha")
def sheared_transform(env):
    """MetaImage TransformMatrix with a 45-degree shear (unit rows): refused with the angle"""
    return Case(mha_file(env, TransformMatrix="1 0 0 0.70710678 0.70710678 0 0 0 1"),
                refused=("axes i and j are 45.00 degrees apart",), fast=True)


@case("mha")
def scaled_transform(env):
    """MetaImage TransformMatrix with a row of length 2: refused (not a rotation)"""
    return Case(mha_file(env, TransformMatrix="2 0 0 0 1 0 0 0 1"), refused=("not a rotation", "2, 1, 1"),
                fast=True)


@case("mha")
def huge_dimsize(env):
    """MetaImage 'DimSize = 65535 65535 65535': refused from the header, with the figure"""
    return Case(mha_file(env, sizes=(65535, 65535, 65535)), refused=("65535 x 65535 x 65535", "GiB"), fast=True,
                memory=64 << 20)


@case("mha")
def patient_name_as_ndims(env):
    """MetaImage 'NDims = <patient name>': refused without quoting it"""
    path = env.scan / "x.mha"
    path.write_bytes(mha_file(env).read_bytes().replace(b"NDims = 3", f"NDims = {SECRET}".encode()))
    return Case(path, refused=("NDims is not a list of numbers",), fast=True)


@case("mha")
def patient_name_as_element_type(env):
    """MetaImage 'ElementType = <patient name>': refused without quoting it"""
    path = env.scan / "x.mha"
    path.write_bytes(mha_file(env).read_bytes().replace(b"MET_SHORT", SECRET.encode()))
    return Case(path, refused=("its ElementType is not supported",), fast=True)


@case("mha")
def garbage_line_in_header(env):
    """MetaImage header with a binary line holding the patient name: refused by line number"""
    path = env.scan / "x.mha"
    blob = mha_file(env).read_bytes()
    path.write_bytes(blob.replace(b"BinaryData", f"\x00\xff{SECRET}\n".encode("latin-1") + b"BinaryData"))
    return Case(path, refused=("line 3 is not 'Key = Value'",), fast=True)


# ---------------------------------------------------------------- raw

@case("raw")
def raw_too_short(env):
    """raw file shorter than the layout: refused with the byte counts"""
    return Case(raw_file(env, env.raw_bytes[:-1]), options=raw_options(),
                refused=("x.raw is too small", "need 1024 bytes", "has 1023"), fast=True)


@case("raw")
def raw_too_long(env):
    """raw file longer than the layout: imported with a warning giving the extra bytes"""
    return Case(raw_file(env, env.raw_bytes + b"tail!"), options=raw_options(),
                warned=("5 bytes after the voxels were ignored",), check=same_voxels)


@case("raw")
def raw_header_past_the_end(env):
    """raw header bytes beyond the file's end: refused"""
    return Case(raw_file(env), options=raw_options(header_bytes=10 ** 12), refused=("too small",), fast=True)


@case("raw")
def raw_huge_shape(env):
    """raw layout of 65535^3 voxels on a 1 kB file: refused at once, no allocation"""
    return Case(raw_file(env), options=raw_options((65535, 65535, 65535)), refused=("65535 x 65535 x 65535",),
                fast=True, memory=64 << 20)


@case("raw")
def raw_fifo(env):
    """a fifo named x.raw: refused at once (no blocking open)"""
    os.mkfifo(env.scan / "x.raw")
    return Case(env.scan / "x.raw", options=raw_options(), refused=("x.raw", "not a regular file"), fast=True)


@case("raw")
def raw_device(env):
    """x.raw a symlink to /dev/zero: refused"""
    (env.scan / "x.raw").symlink_to("/dev/zero")
    return Case(env.scan / "x.raw", options=raw_options(), refused=("not a regular file",), fast=True)


@case("raw")
def raw_nan_spacing(env):
    """raw spacing nan: refused"""
    return Case(raw_file(env), options=raw_options(spacing=(1.0, float("nan"), 1.0)),
                refused=("spacing must be three positive numbers",), fast=True)


@case("raw")
def raw_zero_spacing(env):
    """raw spacing 0: refused"""
    return Case(raw_file(env), options=raw_options(spacing=(1.0, 1.0, 0.0)),
                refused=("spacing must be three positive numbers",), fast=True)


@case("raw")
def raw_all_nan(env):
    """raw float32 voxels that are all NaN: refused"""
    payload = np.full(SHAPE, np.nan, np.float32).tobytes()
    return Case(raw_file(env, payload), options=raw_options(dtype="float32"), refused=("x.raw", "NaN"))


@case("raw")
def raw_float64_overflow(env):
    """raw float64 voxels of 1e300: numpy's overflow warning lands in the import's warnings, prefixed"""
    values = np.ones(SHAPE)
    values[0, 0, 0] = 1e300
    return Case(raw_file(env, values.tobytes(order="F")), options=raw_options(dtype="float64"),
                warned=("x.raw: overflow encountered in cast",))


@case("raw")
def raw_time_point(env):
    """raw layout with time point 5 asked for (--time 5): refused, as for a 3D MetaImage or TIFF (it was ignored)"""
    options = raw_options()
    options.time_index = 5
    return Case(raw_file(env), options=options, refused=("x.raw: time point 5 does not exist", "1 time point"),
                fast=True)


@case("raw")
def raw_unknown_type(env):
    """raw voxel type complex64: refused"""
    return Case(raw_file(env), options=raw_options(dtype="complex64"), refused=("unsupported raw voxel type",),
                fast=True)


# ---------------------------------------------------------------- TIFF

@case("tiff")
def symlinked_slice(env):
    """TIFF folder whose slice_3.tif is a symlink out of the folder: refused"""
    tiff_folder(env)
    os.remove(env.scan / "slice_3.tif")
    (env.scan / "slice_3.tif").symlink_to(env.outside / "slice_3.tif")
    return Case(env.scan, fmt=detect.TIFF, refused=("scan", "refusing to read", "slice_3.tif"))


@case("tiff")
def fifo_slice(env):
    """TIFF folder with a fifo as slice_3.tif: refused at once"""
    tiff_folder(env)
    os.remove(env.scan / "slice_3.tif")
    os.mkfifo(env.scan / "slice_3.tif")
    return Case(env.scan, fmt=detect.TIFF, refused=("slice_3.tif", "not a regular file"), fast=True)


@case("tiff")
def device_slice(env):
    """TIFF folder with slice_3.tif a symlink to /dev/zero: refused"""
    tiff_folder(env)
    os.remove(env.scan / "slice_3.tif")
    (env.scan / "slice_3.tif").symlink_to("/dev/zero")
    return Case(env.scan, fmt=detect.TIFF, refused=("slice_3.tif", "refusing to read"), fast=True)


@case("tiff")
def cut_stack(env):
    """multi-page TIFF cut short: refused as truncated"""
    path = tiff_stack(env)
    path.write_bytes(path.read_bytes()[:1000])      # into the voxels, which come before the page headers
    return Case(path, refused=("x.tif is truncated", "8 pages", "8 x 8 pixels"))


@case("tiff")
def flipped_compressed_page(env):
    """zlib-compressed TIFF page with flipped bytes: refused, no library text"""
    path = tiff_stack(env, compression="zlib")
    blob = path.read_bytes()
    path.write_bytes(flip(blob, 40, 80))
    return Case(path, refused=("x.tif", "cannot be read as TIFF"))


@case("tiff")
def text_named_tif(env):
    """a text file starting with the patient name, named .tif: refused, nothing quoted (tifffile's
    own message quotes the first bytes)"""
    path = env.scan / "x.tif"
    path.write_text(f"{SECRET}\n" * 20)
    return Case(path, refused=("x.tif", "cannot be read as TIFF"), fast=True)


@case("tiff")
def negative_imagej_spacing(env):
    """ImageJ stack with spacing -2: imported mirrored along k, with a warning"""
    def mirrored(result, env, spec):
        assert result.index_to_patient[2, 2] == -2.0
    path = tiff_stack(env, imagej=True, resolution=(1.0, 1.0), description=None,
                      metadata={"spacing": -2.0, "unit": "mm", "axes": "ZYX", "PatientName": SECRET})
    return Case(path, warned=("slice spacing is negative along k", "mirrored"), check=mirrored)


@case("tiff")
def nan_imagej_spacing(env):
    """ImageJ stack with spacing nan: imported with the pixel width, warned"""
    path = tiff_stack(env, imagej=True, resolution=(2.0, 2.0), description=None,
                      metadata={"spacing": float("nan"), "unit": "mm", "axes": "ZYX"})
    return Case(path, warned=("ImageJ slice spacing is not a finite",))


@case("tiff")
def huge_pixel_size(env):
    """TIFF resolution of 1e-7 pixels per mm (10 km pixels): refused with the number"""
    path = tiff_stack(env, resolution=(1e-7, 1e-7), resolutionunit="MILLIMETER")
    return Case(path, refused=("axis i", "1e+07"))


@case("tiff")
def stack_larger_than_memory(env):
    """TIFF stack larger than the memory there is: refused with the figure before allocating"""
    return Case(tiff_stack(env), refused=("8 x 8 x 8 volume needs about 4.5 kiB", "only 4 kiB"), fast=True,
                memory=4096)


@case("tiff")
def lost_last_page(env):
    """plain TIFF pages whose last page offset is broken: tifffile's log line lands in the warnings"""
    path = tiff_stack(env, description=None, metadata=None)
    with tifffile.TiffFile(str(path)) as tif:
        pointer = tif.pages[6].offset + 2 + 12 * len(tif.pages[6].tags)    # page 7's next-IFD pointer
    blob = bytearray(path.read_bytes())
    blob[pointer:pointer + 4] = (10 ** 8).to_bytes(4, "little")
    path.write_bytes(bytes(blob))

    def seven_pages(result, env, spec):
        assert result.shape == (8, 8, 7)
    return Case(path, warned=("x.tif: invalid page offset",), check=seven_pages)


@case("tiff")
def two_series_of_one_size(env):
    """multi-page TIFF of two separate series of 4 pages of 8 x 8 (two writes): refused as two
    series, not as "pages of different sizes" (they are all the same size)"""
    path = tiff_stack(env, data=env.data[:4], photometric="minisblack")
    tifffile.imwrite(str(path), env.data[4:], append=True, photometric="minisblack",
                     description=f"PatientName={SECRET}")
    with tifffile.TiffFile(str(path)) as tif:      # what the case is: 8 pages of one size, in 2 series
        assert len(tif.pages) == 8 and {p.shape for p in tif.pages} == {(8, 8)} and len(tif.series) == 2
    return Case(path, refused=("x.tif: the file holds 2 separate image series (4 x 8 x 8, 4 x 8 x 8)",
                               "save the pages as one stack"), fast=True)


@case("tiff")
def two_series_of_two_sizes(env):
    """multi-page TIFF of a series of 8 x 8 pages and one of 6 x 6: refused as pages of different sizes"""
    path = tiff_stack(env, data=env.data[:4], photometric="minisblack")
    tifffile.imwrite(str(path), env.data[4:, :6, :6], append=True, photometric="minisblack")
    return Case(path, refused=("x.tif: pages of different sizes (4 x 8 x 8, 4 x 6 x 6)",), fast=True)


@case("tiff")
def rgb_stack(env):
    """RGB TIFF stack: refused"""
    return Case(tiff_stack(env, data=np.zeros((4, 8, 8, 3), np.uint8), photometric="rgb"), refused=("colour",))


@case("tiff")
def single_page(env):
    """single-page TIFF: refused, not a volume"""
    return Case(tiff_stack(env, data=env.data[0]), refused=("single image is not a volume",))


# ---------------------------------------------------------------- running them

@pytest.fixture
def env(tmp_path):
    return Env(tmp_path)


@pytest.fixture
def opened(monkeypatch):
    """The resolved path of every file opened (open(), io.open(), os.open()) from now on."""
    paths = []
    real_open, real_os_open = builtins.open, os.open

    def recording_open(file, *args, **kwargs):
        if isinstance(file, (str, bytes, os.PathLike)):
            paths.append(os.path.realpath(os.fsdecode(file)))
        return real_open(file, *args, **kwargs)

    def recording_os_open(path, *args, **kwargs):
        paths.append(os.path.realpath(os.fsdecode(path)))
        return real_os_open(path, *args, **kwargs)

    gc.collect()        # earlier tests' garbage (pydicom's FileSet removes its staging folder) is not the scan's
    monkeypatch.setattr(builtins, "open", recording_open)
    monkeypatch.setattr(io, "open", recording_open)
    monkeypatch.setattr(os, "open", recording_os_open)
    return paths


def no_allocation(*args, **kwargs):
    raise AssertionError("the output was allocated for a scan that must be refused from its header")


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_file(name, env, opened, monkeypatch, capfd):
    spec = CASES[name](env)
    if spec.memory is not None:
        monkeypatch.setattr(references, "available_memory", lambda: spec.memory)
        for module in (nrrd_reader, metaimage, raw, tiff):
            monkeypatch.setattr(module, "allocate_values", no_allocation)
    capfd.readouterr()
    del opened[:]
    out = env.out / "x.vdb"
    job = importing.ImportJob(helpers.openvdb(), str(spec.source), str(out), spec.options, fmt=spec.fmt)
    started = time.perf_counter()
    job.start()         # in a thread, as the UI runs it: a blocking open fails the test instead of hanging it
    job._thread.join(30)
    seconds = time.perf_counter() - started
    assert job.done, f"{name}: the import did not end in 30 s"
    assert not job.cancelled
    captured = capfd.readouterr()
    assert captured.err == "" and captured.out == "", "library messages must go to the warnings, not stderr"

    if not spec.reads_outside:
        allowed = (str(env.scan.resolve()) + os.sep, str(env.out.resolve()) + os.sep)
        own = ("/proc/meminfo", f"/proc/{os.getpid()}/status")     # free memory, the writer's checks
        outside = [p for p in opened if not p.startswith(allowed) and p not in own
                   and not p.startswith((sys.base_prefix, sys.prefix))]
        assert outside == [], f"{name}: opened files outside the scan's folder: {outside}"

    if spec.refused:
        message = job.error
        assert job.result is None and message, f"{name}: expected a refusal, got {job.result}"
        assert "\n" not in message and len(message) < 400, message
        for word in spec.refused:
            assert word in message, f"{name}: {word!r} not in {message!r}"
        for part in SECRET.split("^") + SECRET.split("-"):
            assert part not in message, f"{name}: the message quotes the header: {message!r}"
        assert "Traceback" not in message
        assert os.listdir(env.out) == [], "a refused import left a file behind"
        if spec.fast:
            assert seconds < 2.0, f"{name}: took {seconds:.2f} s"
    else:
        assert job.error == "" and job.result is not None, f"{name}: refused: {job.error}"
        assert os.listdir(env.out) == ["x.vdb"]
        if spec.warned:
            assert any(all(w in line for w in spec.warned) for line in job.result.warnings), job.result.warnings
        for line in job.result.warnings:
            assert "\n" not in line and SECRET not in line
        if spec.check:
            spec.check(job.result, env, spec)


def test_every_format_has_ten_cases():
    counts = {fmt: sum(n.startswith(fmt + "-") for n in CASES) for fmt in ("nrrd", "mha", "raw", "tiff")}
    assert min(counts.values()) >= 10, counts


# ---------------------------------------------------------------- library messages

def test_library_warnings_of_other_threads_pass_through(env):
    """While one thread reads, a warning raised by another thread is not taken into its scan."""
    import threading
    import warnings
    from mida_paint.volume.importers import streams
    inside, outside = threading.Event(), threading.Event()
    seen = []

    def reader():
        with streams.library_messages() as notes:
            warnings.warn("from the reading thread")
            inside.set()
            outside.wait(10)
        seen.extend(notes)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        worker = threading.Thread(target=reader)
        worker.start()
        inside.wait(10)
        warnings.warn("from the main thread")
        outside.set()
        worker.join(10)
    assert seen == ["from the reading thread"]
    assert [str(w.message) for w in caught] == ["from the main thread"]


def test_library_notes_lose_quoted_bytes():
    from mida_paint.volume.importers import streams
    note = streams.library_note("/scans/x.tif", f"<tifffile.TiffFile 'x.tif'> header=b'{SECRET}' is odd\nmore")
    assert note == "x.tif: header='...' is odd"
    # a repr holding both quote characters escapes the one it is quoted with; a fuzzed DICOM header gave
    # pydicom's "invalid literal for int() with base 10: '\x01\x01US...\'...'" and its bytes leaked
    value = "\x01\x01US" + SECRET + "'\"(\x00R"
    note = streams.library_note("IM0001", f"ValueError: invalid literal for int() with base 10: {value!r}")
    assert note == "IM0001: ValueError: invalid literal for int() with base 10: '...'", note
    for text in (f"odd {value!r} and {value!r} end", f"cut off: {repr(value)[:12]}", 'a "b\\" c'):
        note = streams.library_note("f", text)
        assert SECRET not in note and "\\x" not in note and "US" not in note, note


# ---------------------------------------------------------------- progress and cancel inside skips

class CancelAtFirst:
    def __init__(self):
        self.calls = []

    def __call__(self, done, total):
        self.calls.append((done, total))
        raise ImportCancelled()


def test_cancel_inside_a_line_skip(env):
    """A long line skip reports progress before any voxel is read, and so can be cancelled."""
    path = set_fields(nrrd_file(env), line_skip=20000)
    (env.scan / "x.raw").write_bytes(b"\n" * 20000 + env.raw_bytes)
    np.testing.assert_array_equal(nrrd_reader.read(str(path), ReadOptions()).values, env.data)
    progress = CancelAtFirst()
    with pytest.raises(ImportCancelled):
        nrrd_reader.read(str(path), ReadOptions(), progress)
    assert progress.calls == [(0, 1)]


def test_cancel_inside_the_time_skip_of_compressed_4d(env, monkeypatch):
    """Skipping to a late time point of gzip data reports progress (and cancels) per chunk."""
    from mida_paint.volume.importers import streams
    monkeypatch.setattr(streams, "CHUNK_BYTES", 256)
    series = np.random.default_rng(1).integers(0, 1000, SHAPE + (4,)).astype(np.int16)
    path = nrrd_file(env, "t.nrrd", encoding="gzip", data=series, kinds=["space", "space", "space", "time"])
    np.testing.assert_array_equal(nrrd_reader.read(str(path), ReadOptions(time_index=3)).values, series[..., 3])
    progress = CancelAtFirst()
    with pytest.raises(ImportCancelled):
        nrrd_reader.read(str(path), ReadOptions(time_index=3), progress)
    assert progress.calls[0][0] == 0


def test_memory_refusal_takes_milliseconds(env, monkeypatch):
    """A header claiming 65535^3 voxels is refused from the header alone."""
    monkeypatch.setattr(references, "available_memory", lambda: 1 << 30)
    monkeypatch.setattr(nrrd_reader, "allocate_values", no_allocation)
    path = set_fields(nrrd_file(env, "big.nrrd"), sizes="65535 65535 65535")
    started = time.perf_counter()
    with pytest.raises(Exception, match=r"big.nrrd: a 65535 x 65535 x 65535 volume needs about 2[0-9.]+ GiB"):
        nrrd_reader.read(str(path), ReadOptions())
    assert time.perf_counter() - started < 0.1


def test_gzip_member_written_by_gzip_module_reads(env):
    """The end-of-stream check accepts what gzip itself writes (independent of pynrrd)."""
    path = set_fields(nrrd_file(env, encoding="gzip"), data_file="y.raw.gz")
    (env.scan / "y.raw.gz").write_bytes(gzip.compress(env.raw_bytes))
    np.testing.assert_array_equal(nrrd_reader.read(str(path), ReadOptions()).values, env.data)


def test_folder_detection_never_opens_a_fifo(tmp_path):
    """A fifo among a folder's files is not sniffed (opening it would block): the TIFF stack
    beside it is still found, and a folder holding only a fifo is refused, both at once."""
    stack = tmp_path / "stack"
    stack.mkdir()
    os.mkfifo(stack / "aaa_notes")              # walked before the slices
    for k in range(3):
        tifffile.imwrite(stack / f"slice_{k}.tif", np.zeros((4, 4), np.uint16))
    lone = tmp_path / "lone"
    lone.mkdir()
    os.mkfifo(lone / "IM0001")
    started = time.monotonic()
    assert detect.detect_format(str(stack)) == detect.TIFF
    assert detect.detect_format(str(lone)) == detect.DICOM
    assert time.monotonic() - started < 2.0
