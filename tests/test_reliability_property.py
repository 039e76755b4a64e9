"""Property test of the error contract (docs/errors.md) with Hypothesis: malformed rig files, takes and
arguments give exit 2 with one `firerig: error:` line, or success; never a traceback (an exception out of
main), never a changed input. In-process (each example is quick); the hang cases are in test_reliability."""

from __future__ import annotations

import pathlib
import shutil
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from pipeline.cli import main  # first: pins BLAS before numpy loads
from tests import reliability_fixtures as fx

# derandomized (the same examples every run), no shrinking (a failure is reported as generated: on this
# 2-core machine a shrink can take minutes), modest counts (the whole file in well under a minute)
SETTINGS = settings(
    max_examples=20,
    deadline=None,
    derandomize=True,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.integers(-10, 100000), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def toml_value(v) -> str:
    if v is None:
        return '"null"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.encode("unicode_escape").decode().replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(map(toml_value, v)) + "]"
    return "{" + ", ".join(f'"{k.encode("unicode_escape").decode()}" = {toml_value(x)}' for k, x in v.items()) + "}"


LINES = [i for i, line in enumerate(fx.TINY_RIG.splitlines()) if " = " in line]


def contract(capsys, rc) -> None:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if rc == 0:
        return
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("firerig: error:")]
    assert rc == 2 and len(lines) == 1 and len(err.strip().splitlines()) == 1, err


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return fx.make_inputs(tmp_path_factory.mktemp("prop"), main)


@SETTINGS
@given(line=st.sampled_from(LINES), value=VALUES, drop=st.booleans())
def test_malformed_rig_files(tmp_path_factory, capsys, line, value, drop):
    capsys.readouterr()
    d = tmp_path_factory.mktemp("rig")
    lines = fx.TINY_RIG.splitlines()
    key = lines[line].split(" = ")[0]
    lines[line] = "" if drop else f"{key} = {toml_value(value)}"
    rig = d / "rig.toml"
    rig.write_text("\n".join(lines) + "\n")
    before = fx.sha(rig)
    try:
        tomllib.loads(rig.read_text())
    except tomllib.TOMLDecodeError:
        pass
    contract(capsys, main(["sim-models", str(rig), "-o", str(d / "m")]))
    assert fx.sha(rig) == before


@SETTINGS
@given(
    column=st.integers(0, 2),
    value=st.integers(-5, 5),
    shape=st.sampled_from([(2, 3), (2,), (1, 3), (2, 4)]),
    what=st.sampled_from(["framesets/index", "framesets/timestamp_ns", "cameras/cam0/frames"]),
)
def test_malformed_takes(tiny, tmp_path_factory, capsys, column, value, shape, what):
    capsys.readouterr()
    d = tmp_path_factory.mktemp("take")

    def edit(f):
        if what == "framesets/index":
            idx = np.zeros(shape, np.int64)
            idx.reshape(-1)[column % idx.size] = value
            fx.replace_dataset(f, what, idx)
        elif what == "framesets/timestamp_ns":
            fx.replace_dataset(f, what, np.full(shape, value, np.int64))
        else:
            fx.replace_dataset(f, what, np.full(shape + (4,), value, np.int16))

    take = fx.edited_take(tiny["take"], d / "t.h5", edit)
    before = fx.sha(take)
    contract(capsys, main(["inspect", str(take)]))
    assert fx.sha(take) == before


ARG = st.one_of(st.text(max_size=6), st.integers(-3, 5).map(str), st.floats(allow_nan=True).map(str))


@SETTINGS
@given(
    size=st.one_of(ARG, st.tuples(st.integers(-2, 40), st.integers(-2, 40)).map(lambda t: f"{t[0]}x{t[1]}")),
    frames=st.integers(-2, 3),
    fps=ARG,
    timesteps=st.one_of(ARG, st.just("0:1"), st.just("1:")),
    setting=st.tuples(st.sampled_from(["k", "blobs_per_ray", "solver", "seed", "bogus"]), ARG),
)
def test_malformed_arguments(tiny, tmp_path_factory, capsys, size, frames, fps, timesteps, setting):
    capsys.readouterr()
    d = tmp_path_factory.mktemp("args")
    dens = d / "density.h5"
    shutil.copy(tiny["density"], dens)
    before = fx.sha(dens)
    contract(
        capsys,
        main(
            [
                "render",
                str(dens),
                "--turntable",
                "--frames",
                str(frames),
                "--size",
                size,
                "--fps",
                fps,
                "--timesteps",
                timesteps,
                "-o",
                str(d / "r.gif"),
            ]
        ),
    )
    assert fx.sha(dens) == before
    take = pathlib.Path(tiny["take"])
    before = fx.sha(take)
    rc = main(
        [
            "process",
            str(take),
            "--cameras",
            str(tiny["cameras"]),
            "-o",
            str(take),
            "--set",
            f"{setting[0]}={setting[1]}",
            "--force",
        ]
    )
    contract(capsys, rc)
    assert rc == 2 and fx.sha(take) == before  # the output is the input: refused whatever the option
