"""NIfTI, ``.nii`` / ``.nii.gz`` (nibabel).

The affine is nibabel's ``img.affine`` (sform, else qform, else nibabel's fallback) in RAS;
scl_slope/scl_inter are applied when set.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from renderer.readers.common import Reader, ReadOptions, ReadResult, rescale, squeeze_to_3d
from thaumatrope.errors import InputError


def read_nifti(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """NIfTI via nibabel; its arrays index [x, y, z], so the data is transposed to (z, y, x); a
    zero or non-finite pixdim is refused unless the caller gives its own spacing (``options.spacing``)."""
    import nibabel as nib  # here: nibabel is 120 ms of every command's start, --help's too

    try:
        with _nibabel_log_held():
            img = nib.load(str(path))
            stored = _stored_header(path, img)
    except Exception as exc:
        raise InputError(f"{label}: unreadable NIfTI header: {exc}") from None
    data = squeeze_to_3d(_voxels(img.dataobj, label), label, "F")
    zooms = np.asarray(stored["pixdim"][1:4], dtype=np.float64)
    if options.spacing is None and not np.all(np.isfinite(zooms) & (zooms > 0)):  # nibabel would take 1 mm for a 0
        raise InputError(
            f"{label}: NIfTI pixdim must be positive, finite mm, got {zooms.tolist()} (give [volume] spacing)"
        )
    affine = np.asarray(img.affine, dtype=np.float64)
    return ReadResult(data.transpose(2, 1, 0), affine)


READER = Reader("nifti", (".nii.gz", ".nii"), read_nifti)


def _voxels(proxy, label: str) -> np.ndarray:
    """The image's values, rescaled, with at least 3 axes (x, y, z, ...)."""
    try:
        if hasattr(proxy, "get_unscaled"):
            raw = np.asarray(proxy.get_unscaled())
            data = rescale(raw, getattr(proxy, "slope", 1.0), getattr(proxy, "inter", 0.0))
        else:
            data = np.asanyarray(proxy)
    except Exception as exc:
        raise InputError(f"{label}: cannot read NIfTI data: {exc}") from None
    while data.ndim < 3:
        data = data[..., np.newaxis]
    return data


@contextlib.contextmanager
def _nibabel_log_held():
    """nibabel prints its header complaints ("sizeof_hdr should be 348") through a handler of its
    own; for the block they go to the root logger instead, where the command line holds them
    behind its one error line (or prints them after a success)."""
    import nibabel.imageglobals  # here: as nibabel above

    logger = nibabel.imageglobals.logger
    handlers = list(logger.handlers)
    for handler in handlers:
        logger.removeHandler(handler)
    try:
        yield
    finally:
        for handler in handlers:
            logger.addHandler(handler)


def _stored_header(path: Path, img):
    """The NIfTI header as the file stores it: nibabel's own is repaired on load (a zero pixdim
    becomes 1), which would hide a header that states no spacing."""
    from nibabel.openers import ImageOpener  # here: as nibabel above

    name = str(path)
    if not name.endswith((".nii", ".nii.gz")):
        return img.header
    with ImageOpener(name) as handle:
        return type(img.header).from_fileobj(handle, check=False)
