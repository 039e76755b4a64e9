"""Takes started from the dashboard: pipeline.record.record in a thread, into a folder of takes."""

from __future__ import annotations

import os
import pathlib
import tempfile
import threading
import time

from capture.live import LiveState
from recon.errors import OutputError


def check_folder(folder) -> pathlib.Path:
    """A folder takes can be written into (a write probe: permissions, read-only mounts); OutputError if not."""
    d = pathlib.Path(folder)
    if not d.is_dir():
        raise OutputError(f"--folder {folder}: not a folder" + ("" if d.exists() else " (it does not exist)"))
    try:
        fd, probe = tempfile.mkstemp(dir=d, prefix=".firerig-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"--folder {folder}: takes cannot be written there ({e.strerror or e})") from None
    return d


class TakeStarter:
    """start(dashboard) -> LiveState: record a take of `rig` into `folder` (take-YYYYmmdd-HHMMSS.h5) in a
    thread; the dashboard's stop button ends it. record_kw: frames or seconds, compress, preview options."""

    def __init__(self, rig, folder, **record_kw):
        self.rig, self.folder, self.record_kw = rig, pathlib.Path(folder), record_kw
        self.thread: threading.Thread | None = None
        self.summary = None

    def __call__(self, dashboard) -> LiveState:
        from pipeline.record import record

        check_folder(self.folder)
        path = self.folder / time.strftime("take-%Y%m%d-%H%M%S.h5")
        k = 1
        while path.exists():
            path, k = self.folder / time.strftime(f"take-%Y%m%d-%H%M%S-{k}.h5"), k + 1
        live = LiveState(meta={"take": str(path)})

        def run():
            try:
                self.summary = s = record(self.rig, path, live=live, quiet=True, **self.record_kw)
                dashboard.say(
                    f"take {path.name}: {s.framesets} framesets, stopped: {s.stopped}"
                    + (f" ({s.message})" if s.message else "")
                )
            except Exception as e:  # a camera that does not open, a disk that refuses: one line on the page
                dashboard.say(f"take {path.name} failed: {' '.join(str(e).split())}")
            finally:
                live.meta["ended"] = True

        self.thread = threading.Thread(target=run, name="take", daemon=True)
        self.thread.start()
        return live
