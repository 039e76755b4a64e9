"""Shared fixtures: a small simulated take with its true camera models, recorded once per session."""

import pathlib

import pytest

from pipeline.cli import main  # first: it pins BLAS to one thread before numpy loads

ROOT = pathlib.Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "rigs" / "sim-5cam.toml"


@pytest.fixture(scope="session")
def sim_take(tmp_path_factory):
    """(take.h5, cameras/) for 2 framesets of rigs/sim-5cam.toml, recorded through the CLI."""
    d = tmp_path_factory.mktemp("sim_take")
    assert main(["record", str(SIM_RIG), "--frames", "2", "-o", str(d / "take.h5")]) == 0
    assert main(["sim-models", str(SIM_RIG), "-o", str(d / "cameras")]) == 0
    return d / "take.h5", d / "cameras"
