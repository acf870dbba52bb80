"""NRRD, ``.nrrd`` / ``.nhdr`` (pynrrd; attached or detached header, raw, text or gzip/bzip2).

Every ``data file`` form of the NRRD specification (format 5, Sec. 3) is read:

- ``data file: NAME``: one file (pynrrd reads it);
- ``data file: FORMAT MIN MAX STEP [SUBDIM]``: the files named by the sprintf-style ``FORMAT``
  (one ``%d``, as ``slice%03d.raw``) at the integers MIN to MAX inclusive by STEP (negative
  when MIN > MAX);
- ``data file: LIST [SUBDIM]``: the files named one per line on the header's lines that follow.

``SUBDIM`` (default: the dimension minus one) is the dimension of the block each file holds:
the files hold the fastest ``SUBDIM`` axes, one block per index of the slower axes, and must be
as many as those indices (``SUBDIM`` equal to the dimension: the data split into equal parts,
in order). ``line skip`` and ``byte skip`` apply to each file; a relative name is taken from
the header's folder.

The geometry comes from ``space directions`` and ``space origin``, else from ``spacings``, in
whatever patient space the ``space`` field names. ``space directions`` holding NaN or an
infinity are refused: the file states an axis it does not know.
"""

from __future__ import annotations

import re
import zlib
from pathlib import Path

import numpy as np

from renderer.readers.common import Reader, ReadOptions, ReadResult
from thaumatrope.errors import InputError

#: A header line longer than this ends the header scan (it is data, not a field).
HEADER_LINE_LIMIT = 65536
_DATA_FILE = re.compile(r"^data ?file:\s*(.*)$")
_MULTI = re.compile(r"^(?P<format>\S*%\S*)\s+(?P<min>-?\d+)\s+(?P<max>-?\d+)\s+(?P<step>-?\d+)(?:\s+(?P<subdim>\d+))?$")
_LIST = re.compile(r"^LIST(?:\s+(?P<subdim>\d+))?$")


def read_nrrd(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """NRRD via pynrrd in C index order, so the array is already (z, y, x); a zero or non-finite
    spacing is refused unless the caller gives its own (``options.spacing``)."""
    import nrrd  # here: pynrrd is 6 ms of every command's start; each reader imports its format's library

    try:
        split = _split_data_files(path, label)
        if split is None:
            data, header = nrrd.read(str(path), index_order="C")
        else:
            header = nrrd.read_header(split[0])
            data = _read_blocks(nrrd, header, split[1], split[2], path, label)
    except (nrrd.NRRDError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{label}: unreadable NRRD header or data: {exc}") from None
    except (OSError, EOFError, zlib.error) as exc:
        raise InputError(f"{label}: cannot read NRRD data: {exc}") from None
    if data.ndim != 3:
        sizes = list(header.get("sizes", []))
        raise InputError(f"{label}: a volume needs 3 axes, the NRRD has {data.ndim} (sizes {sizes})")
    affine = np.eye(4)
    affine[:3, :3] = _axes(header, label, options.spacing is not None)
    origin = header.get("space origin")
    if origin is not None:
        origin = np.asarray(origin, dtype=np.float64)
        if origin.shape != (3,):
            raise InputError(f"{label}: NRRD space origin must have 3 values, got {origin.tolist()}")
        affine[:3, 3] = np.where(np.isfinite(origin), origin, 0.0)
    return ReadResult(data, affine)


READER = Reader("nrrd", (".nrrd", ".nhdr"), read_nrrd)


def _header_lines(path: Path) -> list[str]:
    """The header's lines (magic first, line ends dropped): up to the blank line that ends an
    attached header, or the end of a detached one."""
    lines = []
    with open(path, "rb") as handle:
        while True:
            raw = handle.readline(HEADER_LINE_LIMIT)
            if not raw:
                break
            text = raw.decode("ascii", "replace").rstrip("\r\n")
            if text.strip() == "" or len(raw) >= HEADER_LINE_LIMIT:
                break
            lines.append(text)
    return lines


def _split_data_files(path: Path, label: str) -> tuple[list[str], list[str], int | None] | None:
    """For the multi-file forms: the header's lines without ``data file`` (and its list), the
    data files' names in order and the ``SUBDIM`` given (None: the default). None for the
    one-file form and attached data, which pynrrd reads as they are."""
    lines = _header_lines(path)
    for number, line in enumerate(lines):
        found = _DATA_FILE.match(line)
        if found is None:
            continue
        value = found.group(1).strip()
        if (listed := _LIST.match(value)) is not None:
            names = [name.strip() for name in lines[number + 1:] if name.strip() and not name.startswith("#")]
            if not names:
                raise InputError(f"{label}: NRRD 'data file: LIST' names no file on the lines after it")
            subdim = listed.group("subdim")
            return lines[:number], names, None if subdim is None else int(subdim)
        if (multi := _MULTI.match(value)) is not None:
            return lines[:number] + lines[number + 1:], _formatted_names(multi, label), (
                None if multi.group("subdim") is None else int(multi.group("subdim"))
            )
        return None
    return None


def _formatted_names(found: re.Match, label: str) -> list[str]:
    """The names ``FORMAT % i`` for i from MIN to MAX inclusive by STEP."""
    first, last, step = (int(found.group(key)) for key in ("min", "max", "step"))
    if step == 0 or (last - first) * step < 0:
        raise InputError(
            f"{label}: NRRD data file range {first} to {last} by {step} is empty (the step must go from min to max)"
        )
    pattern = found.group("format")
    try:
        return [pattern % index for index in range(first, last + (1 if step > 0 else -1), step)]
    except (TypeError, ValueError) as error:
        raise InputError(f"{label}: NRRD data file format {pattern!r} needs one integer conversion ({error})") from None


def _read_blocks(nrrd, header: dict, names: list[str], subdim: int | None, path: Path, label: str) -> np.ndarray:
    """The data of the multi-file forms, (z, y, x) as pynrrd's C order gives it: each file read
    by pynrrd as a one-axis block of its share of the samples, the blocks joined in order."""
    sizes = np.asarray(header["sizes"], dtype=np.int64)
    dimension = int(header.get("dimension", sizes.size))
    subdim = dimension - 1 if subdim is None else subdim
    if not 1 <= subdim <= dimension:
        raise InputError(f"{label}: NRRD data file subdimension {subdim} must lie in 1 to {dimension}")
    total = int(sizes.prod())
    expected = int(sizes[subdim:].prod()) if subdim < dimension else len(names)
    if len(names) != expected or total % len(names):
        raise InputError(
            f"{label}: NRRD names {len(names)} data files; sizes {sizes.tolist()} with subdimension {subdim} "
            f"need {expected}"
        )
    block = dict(header, dimension=1, sizes=np.array([total // len(names)]))
    parts = []
    for name in names:
        block["data file"] = name
        try:
            parts.append(nrrd.read_data(block, None, str(path), index_order="C").ravel())
        except (OSError, EOFError, zlib.error) as exc:
            raise InputError(f"{label}: cannot read NRRD data file {name}: {exc}") from None
        except (nrrd.NRRDError, ValueError) as exc:
            raise InputError(f"{label}: unreadable NRRD data file {name}: {exc}") from None
    return np.concatenate(parts).reshape(tuple(sizes[::-1]))


def _axes(header: dict, label: str, spacing_given: bool) -> np.ndarray:
    """The 3x3 whose column i is the step along file axis i (x, y, z), in mm."""
    directions = header.get("space directions")
    directions = None if directions is None else np.asarray(directions, dtype=np.float64)
    if directions is not None and directions.shape[-1] != 3:
        raise InputError(f"{label}: NRRD space directions have {directions.shape[-1]} components; a volume needs 3")
    if directions is not None and not np.all(np.isfinite(directions)):
        raise InputError(
            f"{label}: NRRD space directions hold non-finite values ({directions.tolist()}); "
            "each of the 3 axes needs a finite direction"
        )
    if directions is not None and directions.shape == (3, 3):
        return directions.T  # row i of 'space directions' is the step along file axis i
    spacings = np.asarray(header.get("spacings", [1.0, 1.0, 1.0]), dtype=np.float64)
    if spacings.shape != (3,):
        raise InputError(f"{label}: NRRD spacings must have 3 values, got {spacings.tolist()}")
    if not spacing_given and not np.all(np.isfinite(spacings) & (spacings > 0)):
        raise InputError(
            f"{label}: NRRD spacings must be positive, finite mm, got {spacings.tolist()} (give [volume] spacing)"
        )
    return np.diag(np.where(np.isfinite(spacings) & (spacings > 0), spacings, 1.0))  # replaced by the caller's
