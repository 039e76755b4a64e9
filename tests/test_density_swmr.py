"""A density file read while its SWMR writer (pipeline.density.DensityWriter, as in `firerig process`) is still
writing it, in another process: what pipeline/density.py promises. The writer stores a timestep only when
the reader says so, so every step is an event, not a wait."""

import multiprocessing

import numpy as np
import pytest

from pipeline.cli import main  # first: it pins BLAS to one thread before numpy loads
from pipeline.density import DensityFile
from recon.errors import InputError

SHAPE, T = (6, 5, 4), 3


def _truth(t: int) -> np.ndarray:
    return np.random.default_rng(t).random(SHAPE).astype(np.float32)


def _writer(path: str, conn) -> None:
    """In a spawned process: create the file, then store timestep t each time the reader sends 'go'."""
    from pipeline.density import DensityWriter
    from recon.geometry import Volume

    prov: dict = {"take": "take.h5", "take_sha256": "0" * 64, "cameras_dir": "cameras", "cameras": ["cam0"]}
    prov |= {"parameters": {"sigma_t": 12.0}, "background_images": []}
    prov |= {"preset": "fast", "timesteps": [0, T], "shape": list(SHAPE)}
    w = DensityWriter(path, Volume((0, 0, 0), (0.4, 0.5, 0.6), SHAPE), np.arange(T) * 0.01, prov)
    conn.send("created")
    for t in range(T):
        assert conn.recv() == "go"
        w.commit(t, _truth(t), (np.zeros((0, 3)), np.zeros(0), np.zeros(0)), {"seconds": 0.1})
        conn.send(t)
    assert conn.recv() == "close"
    conn.send(w.close())


@pytest.mark.timeout(300)
def test_density_read_while_its_writer_runs(tmp_path, capsys):
    path = str(tmp_path / "density.h5")
    ctx = multiprocessing.get_context("spawn")
    ours, theirs = ctx.Pipe()
    proc = ctx.Process(target=_writer, args=(path, theirs))
    proc.start()
    try:
        assert ours.poll(120) and ours.recv() == "created"
        with DensityFile(path) as d:  # open while the writer holds the file: nothing stored yet
            assert list(d.stored) == [] and not d.complete and d.n_timesteps == T
        for t in range(T):
            ours.send("go")
            assert ours.poll(120) and ours.recv() == t
            with DensityFile(path) as d:  # a fresh reader sees exactly the stored prefix, data and flag
                assert list(d.stored) == list(range(t + 1)) and not d.complete
                for s in d.stored:
                    np.testing.assert_array_equal(d.density(int(s)), _truth(int(s)))
            with pytest.raises(InputError, match="not a complete firerig density file"):
                DensityFile(path, complete=True)
        capsys.readouterr()
        assert main(["inspect", path]) == 0  # the CLI reads the live file too
        assert "density.h5" in capsys.readouterr().out
        ours.send("close")
        assert ours.poll(120) and ours.recv() is True
    finally:
        proc.join(60)
        if proc.is_alive():
            proc.kill()
    assert proc.exitcode == 0
    with DensityFile(path, complete=True) as d:
        assert list(d.stored) == list(range(T))
