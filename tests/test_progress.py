"""The progress line of render, import and report: on stderr when it is a terminal (a pty here), absent
when stderr is a pipe (so error lines and logs stay clean)."""

import fcntl
import os
import pty
import struct
import subprocess
import sys
import termios

import numpy as np
import pytest

from pipeline.cli import main  # first: it pins BLAS to one thread before numpy loads

from .conftest import ROOT


def run_on_tty(*args: str) -> tuple[int, str, str]:
    """`python -m pipeline.cli ARGS` with stderr on a pseudo-terminal: (exit status, stderr, stdout)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a terminal 120 wide
    cmd = [sys.executable, "-m", "pipeline.cli", *args]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the child closed its end
            break
        if not data:
            break
        chunks.append(data)
    out = proc.stdout.read().decode() if proc.stdout else ""
    proc.wait(timeout=300)
    os.close(master)
    return proc.returncode, b"".join(chunks).decode(errors="replace"), out


def _density(path) -> None:
    from pipeline.density import DensityWriter
    from recon.geometry import Volume

    shape = (8, 6, 6)
    prov: dict = {"take": "gone.h5", "take_sha256": "0" * 64, "cameras_dir": "gone", "cameras": ["cam0"]}
    prov |= {"parameters": {"sigma_t": 12.0, "I_inf": 240.0}, "timesteps": [0, 2], "shape": [*shape]}
    w = DensityWriter(str(path), Volume((-0.1, -0.1, 0.0), (0.1, 0.1, 0.3), shape), [0.0, 0.05], prov)
    for t in range(2):
        w.commit(t, np.full(shape, 0.5, np.float32), (np.zeros((0, 3)), np.zeros(0), np.zeros(0)), {})
    assert w.close()


@pytest.mark.timeout(300)
def test_render_shows_progress_on_a_terminal_only(tmp_path):
    dens = tmp_path / "density.h5"
    _density(dens)
    args = ["render", str(dens), "--turntable", "--frames", "4", "--size", "64x48", "-o"]
    rc, err, _ = run_on_tty(*args, str(tmp_path / "turn.gif"))
    assert rc == 0 and "render" in err and "4/4" in err and "frame" in err, err
    piped = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", *args, str(tmp_path / "turn2.gif")], cwd=ROOT, capture_output=True
    )
    assert piped.returncode == 0 and b"4/4" not in piped.stderr, piped.stderr


@pytest.mark.timeout(300)
def test_import_shows_progress_on_a_terminal(tmp_path):
    from tests.test_import import N, make_capture

    src, cal = make_capture(tmp_path)
    args = ["import", str(src), "--calibration", str(cal), "-o", str(tmp_path / "t.h5"), "--cameras-out"]
    rc, err, out = run_on_tty(*args, str(tmp_path / "c"))
    assert rc == 0 and "import" in err and f"{3 * N}frame" in err.replace(" ", ""), err
    assert "framesets" in out


def test_report_counts_its_sections(sim_take, tmp_path, monkeypatch):
    """report's bar (here drawn into a buffer: pytest's stderr is no terminal) counts the take and
    calibration sections as they are done."""
    import io

    from tqdm import tqdm

    from pipeline import html_report

    drawn = io.StringIO()
    monkeypatch.setattr(html_report, "progress", lambda **k: tqdm(file=drawn, ascii=True, ncols=100, **k))
    take, cams = sim_take
    assert main(["report", str(take), "-o", str(tmp_path / "r.html")]) == 0
    assert "report: " in drawn.getvalue() and "2/2 [" in drawn.getvalue(), drawn.getvalue()
