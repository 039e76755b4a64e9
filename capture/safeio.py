"""Output safety for every command that writes (docs/errors.md).

- An output is never one of the command's inputs: compared by (st_dev, st_ino) after following links,
  whatever the flags (--force included), also for logs and for the files a command writes into a folder.
- Outputs are written to a temporary name beside the target and renamed into place once complete
  (`replacing`), so a failed or killed command leaves the old file or nothing, never half a file under
  the final name. Takes and density files are the exceptions by design: they are written in place in
  SWMR mode, crash-safe and resumable, and marked complete only when closed.
- An existing file of another kind (a take where a PNG goes...) is replaced only with force=True.

It lives in capture (which calib and pipeline both import) and imports only h5py through capture.h5io.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

from recon.errors import InputError, OutputError

MAGIC = ((b"\x89PNG\r\n\x1a\n", "PNG image"), (b"GIF8", "GIF image"), (b"\xff\xd8\xff", "JPEG image"))


def _identity(path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)  # follows symbolic links
    except OSError:
        return None
    return st.st_dev, st.st_ino


def file_kind(path) -> str | None:
    """What an existing file is: 'take', 'density file', 'chessboard take', 'HDF5 file', 'PNG image',
    'GIF image', 'MP4 video', 'camera model', 'text', 'data', 'folder'; None when absent or empty."""
    p = pathlib.Path(path)
    if p.is_dir():
        return "folder"
    try:
        if p.stat().st_size == 0:
            return None
        with open(p, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return None
    for magic, kind in MAGIC:
        if head.startswith(magic):
            return kind
    if head[4:8] == b"ftyp":
        return "MP4 video"
    if b"\x89HDF\r\n\x1a\n" in head[:8] or _hdf5_later(p):
        return _hdf5_kind(p)
    try:
        text = head.decode()
    except UnicodeDecodeError:
        return "data"
    if p.suffix == ".cameramodel" or "'lensmodel'" in text or '"lensmodel"' in text:
        return "camera model"
    return "text"


def _hdf5_later(p: pathlib.Path) -> bool:
    try:
        from .h5io import read_superblock

        read_superblock(p)
        return True
    except (InputError, OSError):
        return False


def _hdf5_kind(p: pathlib.Path) -> str:
    from .h5io import open_h5

    try:
        with open_h5(p) as f:
            if "density" in f and "done" in f:
                return "density file"
            if "framesets" in f:
                return "take"
            if "calibration" in f:
                return "chessboard take"
            return "HDF5 file"
    except InputError:
        return "damaged HDF5 file"


def input_identities(inputs) -> dict[tuple[int, int], str]:
    """(st_dev, st_ino) -> path of every existing input (files and folders; None entries skipped)."""
    out: dict[tuple[int, int], str] = {}
    for p in inputs:
        if p is None:
            continue
        ident = _identity(p)
        if ident is not None:
            out.setdefault(ident, str(p))
    return out


def check_output(
    path, inputs=(), kind: str | None = None, force: bool = False, same_kinds=(), option: str = "-o"
) -> pathlib.Path:
    """Refuse an output that would harm an input or a file of another kind; returns the path.

    kind: what will be written (file_kind's names); an existing file of another kind (not in
    `same_kinds` either) needs force. Raises OutputError with one line naming the path and the problem.
    """
    p = pathlib.Path(path)
    ids = input_identities(inputs)
    ident = _identity(p)
    if ident is not None and ident in ids:
        same = ids[ident]
        raise OutputError(f"{option} {path}: is the input {same} (the same file); choose another output")
    parent = p.resolve().parent if p.exists() or p.is_symlink() else p.absolute().parent
    if not parent.is_dir():
        raise OutputError(f"{option} {path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{option} {path}: the folder {parent} is not writable")
    if p.is_dir():
        raise OutputError(f"{option} {path}: is a folder; give a file name")
    if kind is not None and p.exists():
        have = file_kind(p)
        if have is not None and have != kind and have not in same_kinds and not force:
            raise OutputError(f"{option} {path}: exists and is a {have}, not a {kind}; pass --force to replace it")
    return p


def check_output_dir(path, inputs=(), writes=(), option: str = "-o") -> pathlib.Path:
    """A folder the command writes files `writes` (names, or glob patterns) into: it may not be an input,
    nor a file, and none of its files that the command writes may be an input."""
    d = pathlib.Path(path)
    ids = input_identities(inputs)
    if (ident := _identity(d)) is not None and ident in ids:
        raise OutputError(f"{option} {path}: is the input {ids[ident]}; choose another folder")
    if d.exists() and not d.is_dir():
        raise OutputError(f"{option} {path}: exists and is not a folder")
    if d.is_dir():
        for pattern in writes:
            for f in d.glob(pattern):
                if (ident := _identity(f)) is not None and ident in ids:
                    raise OutputError(
                        f"{option} {path}: would overwrite {f}, which is the input {ids[ident]}; choose another folder"
                    )
    elif not d.absolute().parent.is_dir():
        raise OutputError(f"{option} {path}: its parent folder does not exist")
    return d


def check_replaced(path, inputs=(), option: str = "-o") -> pathlib.Path:
    """An output (a file or a folder) that the command replaces as a whole: neither it nor anything inside
    it may be an input (compared by device and inode, links followed), and its parent folder must exist."""
    p = pathlib.Path(path)
    if p.is_dir():
        return check_output_dir(p, inputs, ["**/*"], option)
    check_output(p, inputs, option=option)
    return p


def check_log(path, inputs=()) -> pathlib.Path:
    """A log file appended to: not an input, and (when it exists) a text file."""
    p = check_output(path, inputs, option="--log")
    have = file_kind(p)
    if have not in (None, "text"):
        raise OutputError(f"--log {path}: exists and is a {have}, not a text log; choose another log file")
    return p


@contextlib.contextmanager
def replacing(path, suffix: str | None = None):
    """Yields a temporary path beside `path` (same suffix, for writers that go by it); renamed over `path`
    when the block ends without an exception, removed otherwise."""
    p = pathlib.Path(path)
    ext = p.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=f".tmp{ext}", dir=p.absolute().parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # what a plain open() would have made
    try:
        yield tmp
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> None:
    """Write a text file atomically (temporary name, then rename)."""
    with replacing(path) as tmp:
        pathlib.Path(tmp).write_text(text, encoding="utf-8")
