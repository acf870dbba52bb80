"""Tests for renderer.readers: every format round-trips an asymmetric volume, real scans load."""

from __future__ import annotations

import gzip
import random
from pathlib import Path

import nibabel as nib
import nrrd
import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from helpers import SHARED_VOLUMES
from pydicom.dataset import FileDataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

from renderer.readers import FORMATS, READERS, load_volume
from thaumatrope.errors import InputError

NZ, NY, NX = 5, 6, 7
SPACING = (0.5, 0.75, 2.0)  # x, y, z mm
# (x, y, z) probes: corners along each axis plus an interior point.
PROBES = [(0, 0, 0), (NX - 1, 0, 0), (0, NY - 1, 0), (0, 0, NZ - 1), (3, 2, 1), (6, 5, 4)]
VOLUMES = SHARED_VOLUMES


def value(x: int, y: int, z: int) -> int:
    """Distinct for every voxel of the test grid and at most 241, so it fits uint8."""
    return 50 * z + 7 * y + x


def make_zyx(dtype=np.uint16) -> np.ndarray:
    z, y, x = np.meshgrid(np.arange(NZ), np.arange(NY), np.arange(NX), indexing="ij")
    return value(x, y, z).astype(dtype)


def check_data(vol, expected_zyx: np.ndarray) -> None:
    data = vol.data
    assert data.shape == (NZ, NY, NX)
    assert vol.shape_xyz == (NX, NY, NZ)
    assert data.dtype == expected_zyx.dtype.newbyteorder("=")
    assert data.dtype.isnative
    assert data.flags.c_contiguous
    for x, y, z in PROBES:
        assert data[z, y, x] == expected_zyx[z, y, x], (x, y, z)
    np.testing.assert_array_equal(data, expected_zyx)


def check_voxels_xyz(vol, dtype=np.uint16) -> None:
    check_data(vol, make_zyx(dtype))
    for x, y, z in PROBES:
        assert vol.data[z, y, x] == value(x, y, z)


def rotation_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


ORIGIN = np.array([-10.0, 20.5, 3.25])


def oblique_affine() -> np.ndarray:
    affine = np.eye(4)
    affine[:3, :3] = rotation_z(30.0) @ np.diag(SPACING)
    affine[:3, 3] = ORIGIN
    return affine


# ----------------------------------------------------------------------------- raw


@pytest.mark.parametrize("dtype", ["uint8", "uint16", "int16", "uint32", "int32", "float32", "float64"])
@pytest.mark.parametrize("compressed", [False, True])
def test_raw_round_trip(tmp_path, dtype, compressed):
    data = make_zyx(dtype)
    if np.dtype(dtype).kind == "i":
        data = data - np.asarray(100, dtype=dtype)
    elif np.dtype(dtype).kind == "f":
        data = data * np.asarray(0.25, dtype=dtype) + np.asarray(0.125, dtype=dtype)
    path = tmp_path / f"thing_{NX}x{NY}x{NZ}_{dtype}.raw"
    if compressed:
        path = path.with_name(path.name + ".gz")
        with gzip.open(path, "wb") as f:
            f.write(data.astype(np.dtype(dtype).newbyteorder("<")).tobytes())
    else:
        data.astype(np.dtype(dtype).newbyteorder("<")).tofile(path)
    vol = load_volume(path)
    check_data(vol, data)
    assert vol.name == f"thing_{NX}x{NY}x{NZ}_{dtype}"
    np.testing.assert_allclose(vol.affine, np.eye(4))


def test_raw_big_endian_and_spacing(tmp_path):
    data = make_zyx(np.uint16) * 100
    path = tmp_path / f"be_{NX}x{NY}x{NZ}_uint16.raw"
    data.astype(">u2").tofile(path)
    vol = load_volume(path, byte_order="big", spacing=SPACING)
    check_data(vol, data)
    np.testing.assert_allclose(vol.spacing, SPACING)
    np.testing.assert_allclose(vol.extent_mm, np.array(SPACING) * [NX, NY, NZ])
    # Read as little-endian, the bytes come out swapped: byte order matters.
    assert not np.array_equal(load_volume(path).data, data)


def test_raw_explicit_shape_for_other_names(tmp_path):
    data = make_zyx(np.int16)
    path = tmp_path / "scan.bin"
    data.astype("<i2").tofile(path)
    vol = load_volume(path, format="raw", slice_shape=(NY, NX), dtype="int16")
    check_data(vol, data)
    assert vol.name == "scan"


# ----------------------------------------------------------------------------- nrrd


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
@pytest.mark.parametrize("detached", [False, True])
def test_nrrd_round_trip(tmp_path, encoding, detached):
    data = make_zyx(np.int16) - 50
    affine = oblique_affine()
    header = {
        "encoding": encoding,
        "space": "left-posterior-superior",
        "space directions": affine[:3, :3].T,  # one row per axis, x first
        "space origin": ORIGIN,
    }
    path = tmp_path / ("vol.nhdr" if detached else "vol.nrrd")
    nrrd.write(str(path), data, header, detached_header=detached, index_order="C")
    if detached:
        assert len(list(tmp_path.iterdir())) == 2
    vol = load_volume(path)
    check_data(vol, data)
    np.testing.assert_allclose(vol.affine, affine, atol=1e-12)
    np.testing.assert_allclose(vol.spacing, SPACING)
    assert vol.name == "vol"


def test_nrrd_fortran_written_and_spacings_only(tmp_path):
    """Written in pynrrd's default [x, y, z] order with only 'spacings', big-endian."""
    data = make_zyx(np.uint16)
    path = tmp_path / "sp.nrrd"
    xyz = np.asfortranarray(data.transpose(2, 1, 0)).astype(">u2")
    nrrd.write(str(path), xyz, {"spacings": list(SPACING), "endian": "big"})
    vol = load_volume(path)
    check_data(vol, data)
    np.testing.assert_allclose(vol.affine, np.diag([*SPACING, 1.0]))


def test_nrrd_spacing_override_keeps_directions(tmp_path):
    data = make_zyx(np.uint8)
    affine = oblique_affine()
    path = tmp_path / "o.nrrd"
    nrrd.write(str(path), data, {"space directions": affine[:3, :3].T, "space origin": ORIGIN}, index_order="C")
    vol = load_volume(path, spacing=(1.0, 2.0, 3.0))
    np.testing.assert_allclose(vol.spacing, (1.0, 2.0, 3.0))
    np.testing.assert_allclose(vol.affine[:3, :3], rotation_z(30.0) @ np.diag([1.0, 2.0, 3.0]), atol=1e-12)
    np.testing.assert_allclose(vol.affine[:3, 3], ORIGIN)


def detached_header(fields: str, sizes=(NX, NY, NZ), encoding: str = "raw") -> str:
    """A detached NRRD header of int16 little-endian data with the test grid's geometry."""
    return (
        "NRRD0005\ntype: int16\ndimension: 3\n"
        f"sizes: {' '.join(map(str, sizes))}\nendian: little\nencoding: {encoding}\n"
        f"spacings: {' '.join(map(str, SPACING))}\n{fields}"
    )


def write_nrrd_slices(folder: Path, data: np.ndarray, names: list[str], gz: bool = False, skip: bytes = b"") -> None:
    """Slice z of ``data`` into ``names[z]``, after ``skip`` bytes; gzip-compressed when asked."""
    for z, name in enumerate(names):
        payload = data[z].astype("<i2").tobytes()
        (folder / name).write_bytes(skip + (gzip.compress(payload) if gz else payload))


def test_nrrd_formatted_data_files(tmp_path):
    """``data file: FORMAT MIN MAX STEP``: one slice per file, numbered as the format says."""
    data = make_zyx(np.int16) - 60
    write_nrrd_slices(tmp_path, data, [f"quarter.{index}" for index in range(1, NZ + 1)])
    path = tmp_path / "quarter.nhdr"
    path.write_text(detached_header(f"data file: quarter.%d 1 {NZ} 1\n"))
    check_data(load_volume(path), data)
    np.testing.assert_allclose(load_volume(path).spacing, SPACING)
    # Independent reader: ITK's NRRD reader (teem's NrrdIO) reads the same voxels.
    np.testing.assert_array_equal(sitk.GetArrayFromImage(sitk.ReadImage(str(path))), data)


def test_nrrd_formatted_data_files_count_down_with_padding_and_skips(tmp_path):
    """A negative step, a zero-padded format, gzip and a byte skip on every file."""
    data = make_zyx(np.int16)
    write_nrrd_slices(tmp_path, data, [f"s{index:03d}.raw.gz" for index in range(2 * NZ, 0, -2)], gz=True)
    path = tmp_path / "down.nhdr"
    path.write_text(detached_header(f"data file: s%03d.raw.gz {2 * NZ} 2 -2 2\n", encoding="gzip"))
    check_data(load_volume(path), data)
    write_nrrd_slices(tmp_path, data, [f"k{index}" for index in range(NZ)], skip=b"HEAD")
    path.write_text(detached_header(f"byte skip: 4\ndata file: k%d 0 {NZ - 1} 1\n"))
    check_data(load_volume(path), data)


def test_nrrd_listed_data_files(tmp_path):
    """``data file: LIST``: the names on the lines after it, in order; with subdim 3 the data
    is split into equal parts, here two of 105 samples."""
    data = make_zyx(np.int16) + 3
    names = [f"part {index}.raw" for index in "edcba"]  # not sorted, with a space: the list's order rules
    write_nrrd_slices(tmp_path, data, names)
    path = tmp_path / "list.nhdr"
    path.write_text(detached_header("data file: LIST\n" + "\n".join(names) + "\n"))
    check_data(load_volume(path), data)
    np.testing.assert_array_equal(sitk.GetArrayFromImage(sitk.ReadImage(str(path))), data)
    raw = data.astype("<i2").tobytes()
    (tmp_path / "first").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "second").write_bytes(raw[len(raw) // 2 :])
    path.write_text(detached_header("data file: LIST 3\nfirst\nsecond\n"))
    check_data(load_volume(path), data)
    path.write_text(detached_header("data file: LIST 3\nfirst\nsecond\nfirst\nsecond\n"))
    assert_input_error(path, ["names 4 data files"])  # 210 samples do not split into 4 equal parts


@pytest.mark.parametrize(
    ("fields", "expect"),
    [
        (f"data file: gone.%d 1 {NZ} 1\n", ["cannot read NRRD data file gone.1", "No such file"]),
        ("data file: q.%d 1 3 1\n", ["names 3 data files", f"need {NZ}"]),
        ("data file: q.%d 5 1 1\n", ["range 5 to 1 by 1 is empty"]),
        ("data file: LIST\n", ["names no file"]),
        ("data file: q.%d 1 5 1 4\n", ["subdimension 4 must lie in 1 to 3"]),
    ],
)
def test_nrrd_data_file_forms_refused(tmp_path, fields, expect):
    path = tmp_path / "bad.nhdr"
    path.write_text(detached_header(fields))
    message = assert_input_error(path, expect)
    assert message.startswith(str(path)) or "bad.nhdr" in message


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_nrrd_non_finite_space_directions_refused(tmp_path, bad):
    path = tmp_path / "nan.nrrd"
    path.write_bytes(
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nspace: left-posterior-superior\n"
        + f"space directions: (1,0,0) (0,{bad},0) (0,0,1)\n\n".encode()
        + bytes(8)
    )
    assert_input_error(path, ["space directions hold non-finite values", bad])
    assert_input_error(path, ["space directions hold non-finite values"], spacing=(1.0, 1.0, 1.0))


# ----------------------------------------------------------------------------- nifti


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
@pytest.mark.parametrize("endianness", ["<", ">"])
def test_nifti_round_trip(tmp_path, suffix, endianness):
    data = make_zyx(np.int16) - 120
    affine = oblique_affine()
    header = nib.Nifti1Header(endianness=endianness)
    img = nib.Nifti1Image(data.transpose(2, 1, 0), affine, header)  # nibabel indexes [x, y, z]
    img.set_data_dtype(np.int16)
    path = tmp_path / f"brain{suffix}"
    nib.save(img, path)
    vol = load_volume(path)
    check_data(vol, data)
    np.testing.assert_allclose(vol.affine, affine, atol=1e-5)
    assert vol.name == "brain"


def test_nifti_scaled_data(tmp_path):
    data = make_zyx(np.float64) * 0.5 - 3.0
    img = nib.Nifti1Image(data.transpose(2, 1, 0), np.diag([*SPACING, 1.0]))
    img.set_data_dtype(np.int16)  # nibabel stores int16 with scl_slope / scl_inter
    path = tmp_path / "scaled.nii"
    nib.save(img, path)
    vol = load_volume(path)
    assert vol.data.dtype.kind == "f" and vol.data.shape == (NZ, NY, NX)
    np.testing.assert_allclose(vol.data, data, atol=0.01)
    np.testing.assert_allclose(vol.spacing, SPACING)


# ----------------------------------------------------------------------------- metaimage


@pytest.mark.parametrize("suffix", [".mha", ".mhd"])
@pytest.mark.parametrize("compress", [False, True])
def test_metaimage_round_trip(tmp_path, suffix, compress):
    data = make_zyx(np.uint16)
    image = sitk.GetImageFromArray(data)  # SimpleITK takes arrays as [z, y, x]
    image.SetSpacing(SPACING)
    image.SetOrigin(tuple(ORIGIN))
    image.SetDirection(tuple(rotation_z(30.0).ravel()))
    path = tmp_path / f"img{suffix}"
    sitk.WriteImage(image, str(path), compress)
    assert image.GetSize() == (NX, NY, NZ)
    vol = load_volume(path)
    check_data(vol, data)
    np.testing.assert_allclose(vol.affine, oblique_affine(), atol=1e-12)
    assert vol.name == "img"


# ----------------------------------------------------------------------------- dicom


def write_dicom_series(directory: Path, stored: np.ndarray, slope: float, intercept: float, orient, step, origin):
    directory.mkdir()
    series_uid = generate_uid()
    study_uid = generate_uid()
    order = list(range(NZ))
    random.Random(7).shuffle(order)
    for file_index, z in enumerate(order):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        path = directory / f"IM{file_index:04d}"  # file order says nothing about slice order
        ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.StudyInstanceUID = study_uid
        ds.SeriesInstanceUID = series_uid
        ds.Modality = "CT"
        ds.PatientName = "Test^Volume"
        ds.InstanceNumber = file_index + 1  # deliberately not the slice order
        ds.Rows, ds.Columns = NY, NX
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit = 16, 16, 15
        ds.PixelRepresentation = 0
        ds.PixelSpacing = [SPACING[1], SPACING[0]]  # [between rows (y), between columns (x)]
        ds.SliceThickness = SPACING[2]
        ds.ImageOrientationPatient = [float(v) for v in orient]
        ds.ImagePositionPatient = [float(v) for v in (origin + z * step)]
        ds.RescaleSlope = slope
        ds.RescaleIntercept = intercept
        ds.PixelData = stored[z].astype("<u2").tobytes()
        ds.save_as(path, enforce_file_format=True)
    (directory / "notes.txt").write_text("not a DICOM file\n")


def test_dicom_series(tmp_path):
    stored = make_zyx(np.uint16)
    rot = rotation_z(30.0)
    orient = np.concatenate([rot[:, 0], rot[:, 1]])
    step = rot[:, 2] * SPACING[2]
    directory = tmp_path / "series1"
    write_dicom_series(directory, stored, 2.0, -1000.0, orient, step, ORIGIN)
    vol = load_volume(directory)
    expected = stored.astype(np.int16) * 2 - 1000
    check_data(vol, expected)
    assert vol.data[4, 5, 6] == 2 * value(6, 5, 4) - 1000
    np.testing.assert_allclose(vol.affine, oblique_affine(), atol=1e-6)
    assert vol.name == "series1"
    # One file of the series loads the whole series.
    one = load_volume(next(directory.glob("IM*")), format="dicom")
    np.testing.assert_array_equal(one.data, vol.data)


def test_dicom_file_found_by_its_suffix_loads_its_series(tmp_path):
    """A ``.dcm`` name (any case) picks the DICOM reader without ``format``."""
    stored = make_zyx(np.uint16)
    directory = tmp_path / "series"
    write_dicom_series(directory, stored, 1.0, 0.0, [1, 0, 0, 0, 1, 0], np.array([0, 0, SPACING[2]]), ORIGIN)
    first = next(directory.glob("IM*"))
    named = first.rename(first.with_name(first.name + ".DCM"))
    vol = load_volume(named)
    check_data(vol, stored)
    np.testing.assert_allclose(vol.spacing, SPACING)
    assert vol.name == "series"


def test_dicom_fractional_rescale_gives_float(tmp_path):
    stored = make_zyx(np.uint16)
    directory = tmp_path / "pet"
    write_dicom_series(directory, stored, 0.5, 1.25, [1, 0, 0, 0, 1, 0], np.array([0, 0, SPACING[2]]), ORIGIN)
    vol = load_volume(directory, format="dicom")
    assert vol.data.dtype == np.float32
    np.testing.assert_allclose(vol.data, stored * 0.5 + 1.25)
    np.testing.assert_allclose(vol.spacing, SPACING)


# ----------------------------------------------------------------------------- slices


def write_slices(directory: Path, data: np.ndarray, dtype: str) -> None:
    directory.mkdir()
    for z in range(data.shape[0]):
        data[z].astype(dtype).tofile(directory / f"stack.{z + 1}")


def test_slices_big_endian_natural_order(tmp_path):
    nz = 12  # so that stack.10 .. stack.12 sort after stack.2 only in natural order
    z, y, x = np.meshgrid(np.arange(nz), np.arange(NY), np.arange(NX), indexing="ij")
    data = (300 * z + 7 * y + x).astype(np.uint16)  # > 255: byte order shows
    write_slices(tmp_path / "stack", data, ">u2")
    vol = load_volume(tmp_path / "stack", format="slices", slice_shape=(NY, NX), dtype="uint16", byte_order="big")
    assert vol.data.dtype == np.uint16 and vol.data.dtype.isnative and vol.data.flags.c_contiguous
    np.testing.assert_array_equal(vol.data, data)
    assert vol.shape_xyz == (NX, NY, nz)
    np.testing.assert_allclose(vol.spacing, (1.0, 1.0, 1.0))
    assert vol.name == "stack"
    pattern = load_volume(
        str(tmp_path / "stack" / "stack.*"), format="slices", slice_shape=(NY, NX), dtype="uint16",
        byte_order="big", spacing=SPACING,
    )
    np.testing.assert_array_equal(pattern.data, data)
    np.testing.assert_allclose(pattern.spacing, SPACING)
    assert pattern.name == "stack"


# ----------------------------------------------------------------------------- numpy


def test_numpy_files(tmp_path):
    data = make_zyx(np.float32)
    np.save(tmp_path / "a.npy", data)
    check_data(load_volume(tmp_path / "a.npy"), data)
    np.savez(tmp_path / "b.npz", data=data, spacing=np.array(SPACING))
    vol = load_volume(tmp_path / "b.npz")
    check_data(vol, data)
    np.testing.assert_allclose(vol.spacing, SPACING)
    assert vol.name == "b"
    np.savez_compressed(tmp_path / "c.npz", volume=data.astype(">i4"))
    vol = load_volume(tmp_path / "c.npz", format="numpy", spacing=SPACING)
    check_data(vol, data.astype(np.int32))
    np.testing.assert_allclose(vol.spacing, SPACING)


def test_all_formats_agree_on_geometry(tmp_path):
    """The same asymmetric volume in every format gives the same (z, y, x) array and spacing."""
    data = make_zyx(np.uint16)
    raw = tmp_path / f"v_{NX}x{NY}x{NZ}_uint16.raw"
    data.astype("<u2").tofile(raw)
    nrrd.write(str(tmp_path / "v.nrrd"), data, {"spacings": list(SPACING)}, index_order="C")
    nib.save(nib.Nifti1Image(data.transpose(2, 1, 0), np.diag([*SPACING, 1.0])), tmp_path / "v.nii.gz")
    image = sitk.GetImageFromArray(data)
    image.SetSpacing(SPACING)
    sitk.WriteImage(image, str(tmp_path / "v.mha"))
    np.save(tmp_path / "v.npy", data)
    for path in [raw, tmp_path / "v.nrrd", tmp_path / "v.nii.gz", tmp_path / "v.mha", tmp_path / "v.npy"]:
        vol = load_volume(path, spacing=SPACING if path.suffix in (".raw", ".npy") else None)
        np.testing.assert_array_equal(vol.data, data, err_msg=str(path))
        np.testing.assert_allclose(vol.spacing, SPACING, err_msg=str(path))
        np.testing.assert_allclose(vol.extent_mm, [3.5, 4.5, 10.0], err_msg=str(path))


# ----------------------------------------------------------------------------- real scans


@pytest.fixture(scope="module")
def volumes() -> Path:
    if not VOLUMES.is_dir():
        pytest.fail(
            f"real scans not found at {VOLUMES} (expected ../shared/volumes next to the project, or set "
            "THAUMATROPE_VOLUMES)"
        )
    return VOLUMES


def test_real_engine_raw_gz(volumes):
    vol = load_volume(volumes / "engine_256x256x128_uint8.raw.gz")
    assert vol.shape_xyz == (256, 256, 128)
    assert vol.data.dtype == np.uint8
    np.testing.assert_allclose(vol.spacing, (1, 1, 1))
    np.testing.assert_allclose(vol.extent_mm, (256, 256, 128))
    assert vol.name == "engine_256x256x128_uint8"
    assert vol.data.max() > 200


def test_real_bonsai_nrrd(volumes):
    vol = load_volume(volumes / "bonsai.nrrd")
    assert vol.shape_xyz == (256, 256, 256)
    assert vol.data.dtype == np.uint8
    np.testing.assert_allclose(vol.spacing, (1, 1, 1))
    np.testing.assert_allclose(vol.affine[:3, 3], (-128, -128, -128))
    np.testing.assert_allclose(vol.extent_mm, (256, 256, 256))


def test_real_cthead_slices(volumes):
    vol = load_volume(
        volumes / "CThead",
        format="slices",
        slice_shape=(256, 256),
        dtype="uint16",
        byte_order="big",
        spacing=(1.0, 1.0, 2.0),
    )
    assert vol.shape_xyz == (256, 256, 113)
    assert vol.data.dtype == np.uint16 and vol.data.dtype.isnative
    assert 3000 < int(vol.data.max()) < 4096  # 12-bit data: byte order is right (about 3272)
    np.testing.assert_allclose(vol.spacing, (1, 1, 2))
    np.testing.assert_allclose(vol.extent_mm, (256, 256, 226))
    # Natural order: neighbouring slices look alike; in name order (1, 10, 100, ...) they do not.
    d = vol.data.astype(np.float32)
    natural = np.mean(np.abs(np.diff(d, axis=0)))
    by_name = sorted(range(113), key=lambda i: str(i + 1))
    lexical = np.mean(np.abs(np.diff(d[by_name], axis=0)))
    assert natural < 0.5 * lexical


def test_real_mni_nifti(volumes):
    vol = load_volume(volumes / "mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz")
    assert vol.shape_xyz == (197, 233, 189)
    assert vol.data.dtype == np.uint8
    np.testing.assert_allclose(vol.spacing, (1, 1, 1))
    np.testing.assert_allclose(vol.extent_mm, (197, 233, 189))
    assert vol.name == "mni_icbm152_t1_tal_nlin_sym_09a_converted"


# ----------------------------------------------------------------------------- bad inputs


def assert_input_error(path, expect: str | list[str], **kwargs) -> str:
    with pytest.raises(InputError) as info:
        load_volume(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message and message.strip() == message
    assert Path(str(path)).name in message
    for piece in [expect] if isinstance(expect, str) else expect:
        assert piece in message, message
    return message


def test_error_truncated_raw(tmp_path):
    path = tmp_path / f"short_{NX}x{NY}x{NZ}_uint16.raw"
    make_zyx(np.uint16)[:-1].tofile(path)
    assert_input_error(path, ["truncated", str(NX * NY * NZ * 2), str(NX * NY * (NZ - 1) * 2)])


def test_error_truncated_raw_gz(tmp_path):
    path = tmp_path / f"short_{NX}x{NY}x{NZ}_uint8.raw.gz"
    with gzip.open(path, "wb") as f:
        f.write(make_zyx(np.uint8).tobytes()[:100])
    assert_input_error(path, ["truncated", str(NX * NY * NZ), "100"])


def test_error_dims_smaller_than_size(tmp_path):
    path = tmp_path / f"big_{NX}x{NY}x{NZ - 1}_uint16.raw"
    make_zyx(np.uint16).tofile(path)
    assert_input_error(path, ["do not match", str(NX * NY * (NZ - 1) * 2), str(NX * NY * NZ * 2)])


def test_error_dims_larger_than_size(tmp_path):
    path = tmp_path / f"small_{NX}x{NY}x{NZ + 3}_uint16.raw"
    make_zyx(np.uint16).tofile(path)
    assert_input_error(path, [str(NX * NY * (NZ + 3) * 2), str(NX * NY * NZ * 2)])


def test_error_unknown_raw_type(tmp_path):
    path = tmp_path / f"odd_{NX}x{NY}x{NZ}_uint12.raw"
    make_zyx(np.uint16).tofile(path)
    assert_input_error(path, ["unknown type", "uint12"])


def test_error_bad_raw_name(tmp_path):
    path = tmp_path / "engine_256x256_uint8.raw"
    path.write_bytes(b"\0" * 64)
    assert_input_error(path, "NAME_XxYxZ_TYPE")


def test_error_missing_file(tmp_path):
    assert_input_error(tmp_path / "nowhere_8x8x8_uint8.raw", "not found")
    assert_input_error(tmp_path / "nowhere.nii.gz", "not found")


def test_error_unknown_extension(tmp_path):
    path = tmp_path / "volume.xyz"
    path.write_bytes(b"123")
    assert_input_error(path, "format")


def test_error_corrupt_nrrd_header(tmp_path):
    path = tmp_path / "broken.nrrd"
    path.write_bytes(b"NRRD0004\ntype: unsigned char\ndimension: 3\nsizes: 4 4\nencoding: raw\n\n" + b"\0" * 64)
    assert_input_error(path, "NRRD")
    path2 = tmp_path / "garbage.nrrd"
    path2.write_bytes(b"this is not a nrrd file\n\x00\x01")
    assert_input_error(path2, "NRRD")


def test_error_truncated_nrrd_data(tmp_path):
    path = tmp_path / "cut.nrrd"
    nrrd.write(str(path), make_zyx(np.uint16), index_order="C")
    path.write_bytes(path.read_bytes()[:-10])
    assert_input_error(path, "NRRD")


def test_error_corrupt_nifti_and_metaimage(tmp_path):
    bad_nii = tmp_path / "bad.nii.gz"
    bad_nii.write_bytes(b"\x1f\x8b not really gzip")
    assert_input_error(bad_nii, "bad.nii.gz")
    bad_mha = tmp_path / "bad.mha"
    bad_mha.write_text("NDims = 3\nDimSize = 4 4 4\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n")
    assert_input_error(bad_mha, "MetaImage")


def test_error_corrupt_gzip_raw(tmp_path):
    path = tmp_path / f"cut_{NX}x{NY}x{NZ}_uint8.raw.gz"
    path.write_bytes(gzip.compress(make_zyx(np.uint8).tobytes())[:-8])
    assert_input_error(path, "gzip")


def test_error_metaimage_missing_data_file(tmp_path, capfd):
    path = tmp_path / "head.mhd"
    path.write_text("NDims = 3\nDimSize = 4 4 4\nElementType = MET_UCHAR\nElementDataFile = gone.raw\n")
    assert_input_error(path, ["gone.raw", "not found"])
    assert capfd.readouterr().err == ""  # MetaIO's own lines (written by C++ to fd 2) are not shown


def test_error_dicom_missing_slice(tmp_path):
    directory = tmp_path / "gap"
    write_dicom_series(directory, make_zyx(np.uint16), 1.0, 0.0, [1, 0, 0, 0, 1, 0], np.array([0, 0, 2.0]), ORIGIN)
    for f in directory.glob("IM*"):
        if abs(float(pydicom.dcmread(f, stop_before_pixels=True).ImagePositionPatient[2]) - (ORIGIN[2] + 4.0)) < 1e-6:
            f.unlink()
    assert_input_error(directory, "uneven")


def test_error_slice_of_wrong_size(tmp_path):
    data = make_zyx(np.uint16)
    write_slices(tmp_path / "stack", data, ">u2")
    (tmp_path / "stack" / "stack.3").write_bytes(b"\0" * 10)
    message = assert_input_error(
        tmp_path / "stack",
        ["stack.3", "10", str(NX * NY * 2)],
        format="slices",
        slice_shape=(NY, NX),
        dtype="uint16",
        byte_order="big",
    )
    assert "stack.3" in message


def test_error_slice_stack_needs_dtype_and_shape(tmp_path):
    write_slices(tmp_path / "stack", make_zyx(np.uint16), ">u2")
    assert_input_error(tmp_path / "stack", "dtype", format="slices", slice_shape=(NY, NX))
    assert_input_error(tmp_path / "stack", "slice_shape", format="slices", dtype="uint16", byte_order="big")
    assert_input_error(tmp_path / "stack", "byte_order", format="slices", slice_shape=(NY, NX), dtype="uint16")


def test_error_empty_directory(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_input_error(empty, "empty")
    assert_input_error(empty, "empty", format="slices", slice_shape=(NY, NX), dtype="uint8")
    assert_input_error(str(empty / "x.*"), "no files", format="slices", slice_shape=(NY, NX), dtype="uint8")


def test_error_directory_without_dicom(tmp_path):
    write_slices(tmp_path / "plain", make_zyx(np.uint16), ">u2")
    assert_input_error(tmp_path / "plain", ["no DICOM", "slices"])


def test_every_format_but_slices_has_name_endings():
    """The registry lists the formats in the order the unknown-format message names them."""
    assert FORMATS == ("raw", "nrrd", "nifti", "metaimage", "dicom", "slices", "numpy")
    assert [reader.format for reader in READERS] == list(FORMATS)
    assert {reader.format for reader in READERS if reader.suffixes} == set(FORMATS) - {"slices"}


def test_error_bad_arguments(tmp_path):
    path = tmp_path / f"v_{NX}x{NY}x{NZ}_uint8.raw"
    make_zyx(np.uint8).tofile(path)
    assert_input_error(path, "format", format="tiff")
    assert_input_error(path, "spacing", spacing=(1.0, 0.0, 1.0))
    assert_input_error(path, "byte_order", byte_order="middle")
    np.save(tmp_path / "flat.npy", np.zeros((4, 4)))
    assert_input_error(tmp_path / "flat.npy", "3 axes")
