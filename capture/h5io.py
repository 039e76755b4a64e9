"""The one way firerig opens an HDF5 file for reading (takes, density files, chessboard takes).

Guarantee: an open either succeeds or raises InputError in bounded time, never hangs. Before h5py touches
the file, its superblock is read by hand (HDF5 File Format Specification, section II.A: versions 0-3):
a file shorter than the end-of-file address its superblock records is truncated (an interrupted copy
or write) and is refused there, since HDF5 would read past the end and, as a SWMR reader, retry the
failing metadata reads (measured: forever, for a density file cut at 50 %). The read-only SWMR open that a
take or density file killed mid-write needs is tried only when the superblock's consistency flags say a
SWMR writer had the file open (version 3), never as a blind retry on a damaged file.
"""

from __future__ import annotations

import dataclasses
import os
import struct
import time

import h5py

from recon.errors import InputError

SIGNATURE = b"\x89HDF\r\n\x1a\n"
SWMR_WRITE_FLAG = 0x04  # version-3 superblock: file consistency flag "opened for SWMR writing"
WRITE_FLAG = 0x01


@dataclasses.dataclass(frozen=True)
class Superblock:
    offset: int  # of the signature (a user block before it: 512, 1024, ...)
    version: int
    base: int  # base address (absolute byte offset of address 0)
    eof: int  # end-of-file address, relative to base
    flags: int  # file consistency flags

    @property
    def end(self) -> int:
        """Bytes the file must hold."""
        return self.base + self.eof


def read_superblock(path, what: str = "HDF5 file") -> Superblock:
    """The superblock of the HDF5 file at `path`; InputError when there is none or it is cut short."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        offset = 0
        while offset + 8 <= size:  # the signature is at 0, 512, 1024, 2048, ...
            fh.seek(offset)
            if fh.read(8) == SIGNATURE:
                break
            offset = 512 if offset == 0 else offset * 2
        else:
            raise InputError(f"{path}: not a readable {what} (no HDF5 signature)")
        head = fh.read(120)
    try:
        version = head[0]
        if version in (0, 1):
            o = head[5]  # size of offsets
            flags = struct.unpack_from("<I", head, 12)[0]
            at = 16 + (4 if version == 1 else 0)  # base address follows the fixed fields
            fmt = {4: "<I", 8: "<Q", 2: "<H"}[o]
            base, _free, eof = (struct.unpack_from(fmt, head, at + i * o)[0] for i in range(3))
        elif version in (2, 3):
            o, flags = head[1], head[3]
            fmt = {4: "<I", 8: "<Q", 2: "<H"}[o]
            base, _ext, eof = (struct.unpack_from(fmt, head, 4 + i * o)[0] for i in range(3))
        else:
            raise InputError(f"{path}: not a readable {what} (unknown superblock version {version})")
    except (IndexError, KeyError, struct.error):
        raise InputError(f"{path}: not a readable {what} (truncated or damaged superblock, {size} bytes)") from None
    if base == 0 and offset:
        base = offset
    return Superblock(offset, version, base, eof, flags)


def check_complete(path, what: str = "HDF5 file") -> Superblock:
    """The superblock, after checking that the file holds every byte it records (InputError if not)."""
    sb = read_superblock(path, what)
    size = os.path.getsize(path)
    if size < sb.end and sb.flags & WRITE_FLAG:
        time.sleep(0.2)  # a live writer may be extending the file right now
        size = os.path.getsize(path)
    if size < sb.end:
        raise InputError(
            f"{path}: truncated HDF5 file: {size} bytes of the {sb.end} its superblock records "
            "(an interrupted copy or write?)"
        )
    return sb


def open_h5(path, what: str = "HDF5 file") -> h5py.File:
    """Open an HDF5 file read-only, also one whose SWMR writer is running or was killed; bounded time.

    `what` names the kind in messages ("take", "density file"...). Raises InputError for a missing,
    truncated, damaged or non-HDF5 file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if not os.path.isfile(path):
        raise InputError(f"{path}: not a file (a {what} is expected)")
    try:
        sb = check_complete(path, what)
    except InputError:
        raise
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        return h5py.File(path, "r")
    except OSError as e:
        plain = str(e).splitlines()[0][:120] if str(e) else e.__class__.__name__
    if sb.version >= 3 and sb.flags & SWMR_WRITE_FLAG:
        try:
            return h5py.File(path, "r", swmr=True, libver="latest")
        except (OSError, RuntimeError, ValueError) as e:
            plain = str(e).splitlines()[0][:120] if str(e) else e.__class__.__name__
    raise InputError(f"{path}: not a readable {what} ({plain})")
