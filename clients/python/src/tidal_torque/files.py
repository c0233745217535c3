"""What is uploaded: local files, their labels and parts, found as ``ttt remote upload`` finds them.

A Gadget binary file (format 1 or 2, either byte order) is labelled from its header: a
snapshot by its redshift (``z0``, ``z1.2``, ``z50``), a GADGET-4 FoF/SUBFIND catalogue by
``fof_`` and its redshift's label; its ``NumFiles`` says whether it is one part of several
(``snapshot_005.3`` is part 3). Other files (HDF5, Rockstar) are uploaded under a label the
caller gives, in a mapping ``{label: path or [part paths]}``: reading their headers would need
more than the standard library.
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Union

PathLike = Union[str, "os.PathLike[str]"]
#: What :meth:`tidal_torque.Client.upload` takes: a path (file, directory, or the base name of a
#: multi-file snapshot), several, or a mapping from labels to a path or to the list of a
#: multi-file snapshot's parts in order.
Uploadable = Union[PathLike, Iterable[PathLike], Mapping[str, Union[PathLike, Iterable[PathLike]]]]

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_ROCKSTAR_MAGIC = 0xFADEDACEC0C0D0D0
_SNAPSHOT_HEADER_BYTES = 256
_CATALOGUE_HEADER_BYTES = 80
_PART_SUFFIX = re.compile(r"^(?P<base>.+)\.(?P<part>\d+)(?P<ext>\.hdf5|\.h5)?$")
_HASH_BLOCK = 1 << 20


@dataclass(frozen=True)
class Header:
    """What a Gadget binary header says about labelling: the kind, redshift and file count."""

    kind: str  # "snapshot" or "catalogue"
    redshift: float
    num_files: int


@dataclass(frozen=True)
class Part:
    """One file to upload: part ``part`` of ``parts`` under ``label``."""

    path: Path
    label: str
    part: int
    parts: int
    bytes: int


def redshift_label(z: float) -> str:
    """The label of a snapshot at redshift ``z``, as ``ttt demo`` and ``ttt remote`` name them.

    One decimal (``z1.2``, ``z0.6``, ``z50``), more only when one would round a non-zero
    redshift to zero (``z0.02``).
    """
    decimals = 1
    text = f"{z:.1f}"
    while z != 0.0 and float(text) == 0.0 and decimals < 6:
        decimals += 1
        text = f"{z:.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    if text == "-0":
        text = "0"
    return f"z{text}"


def file_kind(path: Path) -> str:
    """``hdf5``, ``rockstar``, ``gadget`` (a binary snapshot or catalogue) or ``other``."""
    with path.open("rb") as f:
        head = f.read(8)
        if head == _HDF5_SIGNATURE:
            return "hdf5"
        # HDF5 may follow a user block of 512, 1024, 2048, … bytes.
        offset = 512
        size = path.stat().st_size
        while offset + 8 <= size:
            f.seek(offset)
            if f.read(8) == _HDF5_SIGNATURE:
                return "hdf5"
            offset *= 2
    if len(head) == 8 and _ROCKSTAR_MAGIC in (
        struct.unpack("<Q", head)[0],
        struct.unpack(">Q", head)[0],
    ):
        return "rockstar"
    return "gadget" if gadget_header(path) is not None else "other"


def gadget_header(path: Path) -> Header | None:
    """The header of a Gadget binary file (format 1 or 2), or ``None`` if it is not one.

    A snapshot's first record holds 256 bytes (redshift at byte 80, ``NumFiles`` at 124); a
    GADGET-4 catalogue's holds 80 (``NumFiles`` at 48, redshift at 64). Format 2 puts an 8-byte
    block label record before it.
    """
    with path.open("rb") as f:
        data = f.read(20 + _SNAPSHOT_HEADER_BYTES + 4)
    for order in ("<", ">"):
        offset = 0
        if len(data) >= 20 and struct.unpack(order + "i", data[:4])[0] == 8:
            offset = 16  # format 2: [8]["HEAD"][next][8], then the header record
        if len(data) < offset + 4:
            continue
        marker = struct.unpack(order + "i", data[offset : offset + 4])[0]
        body = data[offset + 4 :]
        if marker == _SNAPSHOT_HEADER_BYTES and len(body) >= marker + 4:
            (end,) = struct.unpack(order + "i", body[marker : marker + 4])
            if end != marker:
                continue
            (redshift,) = struct.unpack(order + "d", body[80:88])
            (num_files,) = struct.unpack(order + "i", body[124:128])
            return Header("snapshot", redshift, num_files)
        if marker == _CATALOGUE_HEADER_BYTES and len(body) >= marker + 4:
            (end,) = struct.unpack(order + "i", body[marker : marker + 4])
            if end != marker:
                continue
            (num_files,) = struct.unpack(order + "i", body[48:52])
            (redshift,) = struct.unpack(order + "d", body[64:72])
            return Header("catalogue", redshift, num_files)
    return None


def part_of(path: Path) -> tuple[Path, int] | None:
    """The base name and part number of ``snap_005.3`` (or ``snap_005.3.hdf5``), else ``None``."""
    m = _PART_SUFFIX.match(path.name)
    if m is None:
        return None
    return path.with_name(m["base"] + (m["ext"] or "")), int(m["part"])


def parts_of_base(base: Path) -> list[Path]:
    """The files ``base.0``, ``base.1``, … (or ``base.0.hdf5``, …) of a multi-file snapshot."""
    for ext in ("", ".hdf5", ".h5"):
        stem = base.name[: -len(ext)] if ext and base.name.endswith(ext) else base.name
        found = []
        k = 0
        while (p := base.with_name(f"{stem}.{k}{ext}")).is_file():
            found.append(p)
            k += 1
        if found:
            return found
    return []


def sha256_file(path: Path, advance: Callable[[int], object] = lambda n: None) -> str:
    """SHA-256 of the file (lowercase hex), streamed; ``advance(n)`` after each block."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(_HASH_BLOCK):
            h.update(block)
            advance(len(block))
    return h.hexdigest()


def collect_parts(paths: Uploadable, label: str | None, note: Callable[[str], None]) -> list[Part]:
    """The files to upload, with labels and parts, as ``ttt remote upload`` collects them.

    In a directory, files that are not Gadget binary are passed over with a ``note``; named
    alone, such a file is an error unless a label is given for it.
    """
    if isinstance(paths, Mapping):
        if label is not None:
            raise ValueError("label= names one snapshot: the mapping already labels them")
        out: list[Part] = []
        for lab, value in paths.items():
            if isinstance(value, (str, os.PathLike)):
                members = _files_of(Path(value))
            else:
                members = [Path(v) for v in value]
            out.extend(_labelled(members, str(lab)))
        return _checked(out)
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    files: list[tuple[Path, bool]] = []
    for p in map(Path, paths):
        if p.is_dir():
            files.extend((f, True) for f in sorted(p.iterdir()) if f.is_file())
        else:
            files.extend((f, False) for f in _files_of(p))
    if label is not None:
        return _checked(_labelled([f for f, _ in files], label))
    out = []
    owners: dict[str, Path] = {}
    for path, in_dir in files:
        kind = file_kind(path)
        header = gadget_header(path) if kind == "gadget" else None
        if header is None:
            why = {
                "hdf5": "an HDF5 file: upload it with a label, {label: path}",
                "rockstar": "a Rockstar catalogue: upload it with a label, {label: path}",
            }.get(kind, "neither a Gadget snapshot nor a halo catalogue")
            if in_dir:
                note(f"{path}: {why}, passed over")
                continue
            raise ValueError(f"{path} is {why}")
        prefix = "fof_" if header.kind == "catalogue" else ""
        lab = prefix + redshift_label(header.redshift)
        parts = max(header.num_files, 1)
        if parts > 1:
            found = part_of(path)
            if found is None:
                raise ValueError(
                    f"{path} says it is one of {parts} files, but its name does not end in .<part>"
                )
            owner, part = found
        else:
            owner, part = path, 0
        other = owners.setdefault(lab, owner)
        if other != owner:
            raise ValueError(
                f"{other} and {owner} would both be labelled {lab}; upload them separately "
                "with a label"
            )
        out.append(Part(path, lab, part, parts, path.stat().st_size))
    return _checked(out)


def _files_of(path: Path) -> list[Path]:
    """A file (with its sibling parts if it is one of a set), or a set's base name's parts."""
    if path.is_file():
        return [path]
    parts = parts_of_base(path)
    if not parts:
        raise FileNotFoundError(f"no snapshot at {path}")
    return parts


def _labelled(files: list[Path], label: str) -> list[Part]:
    """``files`` as the parts of the snapshot ``label``: Gadget binary parts numbered by their
    names and headers (``snap.3`` of ``NumFiles`` 8), any others in the order given."""
    headers = [gadget_header(f) for f in files]
    if all(h is not None and h.num_files > 1 for h in headers):
        out = []
        for f, h in zip(files, headers):
            found = part_of(f)
            if found is None or h is None:
                raise ValueError(
                    f"{f} says it is one of several files, but its name does not end in .<part>"
                )
            out.append(Part(f, label, found[1], h.num_files, f.stat().st_size))
        return out
    n = len(files)
    return [Part(f, label, k, n, f.stat().st_size) for k, f in enumerate(files)]


def _checked(parts: list[Part]) -> list[Part]:
    if not parts:
        raise ValueError("no snapshot found to upload")
    return parts
