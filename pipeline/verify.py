"""`firerig verify FILE`: read every chunk of a take or density file and report damage by camera and frame
(takes) or by timestep (density files). Layout-2 files carry HDF5 Fletcher-32 checksums on their data, so a
flipped byte is found; datasets without checksums (layout-1 files, small unchunked arrays) can only be
read, and the report says which. Exit status 0: intact; 1: damage found; 2: not a readable HDF5 file."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np

from capture.h5io import open_h5


@dataclasses.dataclass
class Damage:
    dataset: str  # HDF5 path
    index: int  # first row of the damaged chunk (frame, timestep...)
    rows: int  # rows in the chunk
    error: str


@dataclasses.dataclass
class Verification:
    path: str
    kind: str  # "take", "density file", "HDF5 file"
    checked: int = 0  # chunks read whose checksum HDF5 verified
    unverified: list[str] = dataclasses.field(default_factory=list)  # datasets read without checksums
    damage: list[Damage] = dataclasses.field(default_factory=list)
    frameset_index: tuple | None = None  # takes: (camera names, framesets' [T, C] frame index)

    @property
    def ok(self) -> bool:
        return not self.damage


def _has_checksum(ds: h5py.Dataset) -> bool:
    plist = ds.id.get_create_plist()
    return any(plist.get_filter(i)[0] == h5py.h5z.FILTER_FLETCHER32 for i in range(plist.get_nfilters()))


def _read_chunks(name: str, ds: h5py.Dataset, out: Verification) -> None:
    """Read ds chunk by chunk (all at once when contiguous), recording each chunk that fails."""
    checked = _has_checksum(ds)
    if not checked:
        out.unverified.append(name)
    if ds.chunks is None or ds.size == 0:
        try:
            ds[()]
        except OSError as e:
            out.damage.append(Damage(name, 0, len(ds) if ds.shape else 1, str(e).splitlines()[0]))
        return
    for sel in ds.iter_chunks():
        try:
            ds[sel]
            out.checked += checked
        except OSError as e:
            first = sel[0] if isinstance(sel, tuple) else sel
            out.damage.append(Damage(name, int(first.start or 0), int(first.stop - (first.start or 0)), str(e)[:80]))


def verify(path) -> Verification:
    """Read every chunk of every dataset of the HDF5 file at `path` (InputError when it cannot be opened)."""
    with open_h5(path, "take or density file") as f:
        kind = "density file" if "density" in f and "done" in f else "take" if "framesets" in f else "HDF5 file"
        out = Verification(str(path), kind)
        names: list[str] = []
        f.visititems(lambda n, obj: names.append(n) if isinstance(obj, h5py.Dataset) else None)
        for name in names:
            _read_chunks(name, f[name], out)
        out.frameset_index = _frameset_index(f) if kind == "take" else None
    return out


def _frameset_index(f: h5py.File) -> tuple[list[str], np.ndarray] | None:
    try:
        return [str(n) for n in f["framesets"].attrs["cameras"]], f["framesets/index"][()]
    except (KeyError, OSError):
        return None


def describe(d: Damage, kind: str, index) -> str:
    """One line naming what a damaged chunk held: camera and frame(s) with their framesets, or timestep(s)."""
    rows = f"{d.index}" if d.rows == 1 else f"{d.index}..{d.index + d.rows - 1}"
    parts = d.dataset.split("/")
    if kind == "take" and len(parts) == 3 and parts[0] == "cameras":
        what = "frame" if parts[2] == "frames" else f"{parts[2]} of frame"
        where = f"camera {parts[1]}, {what}{'s' * (d.rows > 1)} {rows}"
        if index is not None and parts[1] in index[0]:
            col = index[1][:, index[0].index(parts[1])]
            fs = np.flatnonzero((col >= d.index) & (col < d.index + d.rows))
            more = " ..." if len(fs) > 8 else ""
            where += f" (frameset{'s' * (len(fs) > 1)} {', '.join(map(str, fs[:8]))}{more})" if len(fs) else ""
        return f"  DAMAGED {where}: {d.error}"
    if kind == "density file" and parts[0] in ("density", "velocity"):
        return f"  DAMAGED {parts[0]} of timestep {rows}: {d.error}"
    return f"  DAMAGED /{d.dataset} rows {rows}: {d.error}"


def report_lines(v: Verification) -> list[str]:
    """The report: a summary line, one line per damaged chunk, and what could not be verified."""
    index = v.frameset_index
    head = f"{v.path}: {v.kind}, {v.checked} chunks read and checksum-verified"
    lines = [head + (f", {len(v.damage)} DAMAGED" if v.damage else ", no damage found")]
    lines += [describe(d, v.kind, index) for d in v.damage]
    if v.unverified:
        shown = ", ".join("/" + n for n in v.unverified[:6]) + (" ..." if len(v.unverified) > 6 else "")
        lines.append(f"  read but not verifiable (no checksums): {len(v.unverified)} datasets: {shown}")
    return lines
