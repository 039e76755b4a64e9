"""The docs against the code: the README's API block run as written, every documented default of
recon.ReconOptions, the presets table of docs/batch.md and the colour scales docs/pictures.md describes."""

import ast
import dataclasses
import re

import numpy as np
import pytest

from pipeline.cli import main  # first: it pins BLAS to one thread before numpy loads
from recon import ReconOptions, presets

from .conftest import ROOT

DOCS = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
FIELDS = [f.name for f in dataclasses.fields(ReconOptions)]
NAME = "|".join(FIELDS)
# `name=value` inside backticks (tables, code spans)
ASSIGNED = re.compile(rf"`({NAME})=([^`]+)`")
# prose: `name` (VALUE) or `name`, default VALUE, VALUE a number, a code span or on/off/true/false
VALUE = r"(-?\d[\d.e+-]*|`[^`]+`|on|off|true|false)"
PROSE = re.compile(rf"`({NAME})`(?: \(|, default ){VALUE}[),]")
WORDS = {"on": True, "off": False, "true": True, "false": False}


def _literal(text: str):
    """A documented value as Python: a number, a quoted string, True/False/None, on/off, or a bare word."""
    text = text.strip("`")
    if text in WORDS:
        return WORDS[text]
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def documented_defaults() -> list[tuple[str, int, str, object]]:
    """(file, line, option, value) for every default the docs state: `name=value` in a table whose header
    says 'default' (the first value of each option in a row), and `name` (V) / `name`, default V in prose."""
    found = []
    for path in DOCS:
        in_table = in_default_table = False
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if not line.startswith("|"):
                in_table = in_default_table = False
            elif not in_table:  # a table's header row
                in_table, in_default_table = True, "default" in line.lower()
                continue
            where = (path.relative_to(ROOT).as_posix(), i)
            if in_default_table:
                seen = set()
                for m in ASSIGNED.finditer(line):
                    if m.group(1) not in seen:
                        seen.add(m.group(1))
                        found.append((*where, m.group(1), _literal(m.group(2))))
            for m in PROSE.finditer(line):
                found.append((*where, m.group(1), _literal(m.group(2))))
    return found


def test_every_documented_default_is_reconoptions_default():
    defaults = ReconOptions()
    found = documented_defaults()
    wrong = [f"{p}:{i}: {n} documented {v!r}, code {getattr(defaults, n)!r}" for p, i, n, v in found]
    wrong = [w for w, (_, _, n, v) in zip(wrong, found) if getattr(defaults, n) != v]
    assert not wrong, "\n".join(wrong)
    # the checker finds the docs' defaults at all: reconstruction.md's table names most options, and the
    # space-time ones are in prose (a change of how docs write defaults must change this test too)
    names = {n for _, _, n, _ in found}
    assert len(names) >= 22, sorted(names)
    assert {"blobs_per_ray", "k", "refine_iterations", "window", "voxel_iterations", "select", "hull", "seed"} <= names


def test_checker_catches_a_drifted_default(tmp_path, monkeypatch):
    """The drift this test was written for (blobs_per_ray 0.25 in the docs, 0.5 in the code) is caught."""
    doc = tmp_path / "d.md"
    doc.write_text("| step | options (default first) |\n|---|---|\n| tiling | `k=2`, `blobs_per_ray=0.25` |\n")
    monkeypatch.setattr("tests.test_docs.DOCS", [doc])
    monkeypatch.setattr("tests.test_docs.ROOT", tmp_path)
    assert [(n, v) for _, _, n, v in documented_defaults()] == [("k", 2), ("blobs_per_ray", 0.25)]


def test_batch_presets_table_matches_recon_presets():
    text = (ROOT / "docs" / "batch.md").read_text()
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| `(\w+)` \|([^|]*)\|", text, re.M)}
    assert set(rows) == set(presets.PRESETS), "docs/batch.md's presets table lacks or has extra presets"
    base = ReconOptions()
    for name, opts in presets.PRESETS.items():
        differs = {k: v for k, v in opts.to_dict().items() if v != getattr(base, k)}
        documented = {m.group(1): _literal(m.group(2)) for m in ASSIGNED.finditer(rows[name])}
        assert documented == differs, f"docs/batch.md, preset {name}"


def _python_block(text: str, after: str) -> str:
    start = text.index("```python\n", text.index(after)) + len("```python\n")
    return text[start : text.index("```\n", start)]


@pytest.mark.slow
def test_readme_api_block_runs_as_written(sim_take, tmp_path, monkeypatch):
    """The README's 'The Python API' block, unchanged, in a folder holding the take, its true camera models
    and a density file `process` wrote (one timestep, the fast preset)."""
    take, cams = sim_take
    (tmp_path / "take.h5").symlink_to(take)
    (tmp_path / "cameras").symlink_to(cams)
    monkeypatch.chdir(tmp_path)
    args = ["process", "take.h5", "--cameras", "cameras/", "-o", "density.h5", "--preset", "fast"]
    assert main([*args, "--timesteps", "0:1", "--workers", "1"]) == 0
    scope: dict = {}
    exec(compile(_python_block((ROOT / "README.md").read_text(), "## The Python API"), "README.md", "exec"), scope)
    assert scope["rho"].shape == scope["volume"].shape and scope["rho"].max() > 0
    assert scope["img"].shape == tuple(scope["held_out"].imagersize()[::-1])
    assert scope["seq"][1].velocity.shape == (*scope["coarse"].shape, 3)
    assert scope["da"].dims[0] == "time"


def test_pictures_scales_as_documented(monkeypatch):
    """docs/pictures.md: render's colour bar tops at I_inf - 1 (or --vmax); evaluate's rows run 0 .. the
    recorded maximum for recorded and reconstruction, +- a quarter of it for the difference."""
    import matplotlib.pyplot as plt

    from pipeline import rendering
    from pipeline.report import _heldout_figure

    seen = []
    monkeypatch.setattr(rendering, "annotated_frame", lambda image, vmax, *a, **k: seen.append(vmax))
    image = np.zeros((4, 4))
    rendering._frame(image, None, None, rendering.Look(box=False), 239.0, "")
    rendering._frame(image, None, None, rendering.Look(box=False, vmax=50.0), 239.0, "")
    assert seen == [239.0, 50.0]

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)
    recorded = {"a": np.full((4, 4), 80.0), "b": np.full((4, 4), 160.0)}
    renders = {n: (im * 0.9, 0.1) for n, im in recorded.items()}
    _heldout_figure(renders, recorded, 0, "ray", None, __import__("io").BytesIO(), "t")
    clims = [im.get_clim() for ax in figures[0].axes for im in ax.get_images()]
    assert clims == [(0, 80), (0, 80), (-20, 20), (0, 160), (0, 160), (-40, 40)]
