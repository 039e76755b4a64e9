"""One number per figure (process and evaluate agree on a take with a background part; the provenance names
the background used) and `firerig report`: a self-contained page that headless Chromium (Debian's chromium)
loads without console messages, every image decoded, the screenshot not blank."""

import base64
import json
import pathlib
import re
import shutil
import subprocess

import h5py
import numpy as np
import pytest
from PIL import Image

from pipeline.cli import main

CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install -y --no-install-recommends chromium)"
)
PROBE = (
    "<script>window.addEventListener('load', () => { for (const im of document.images) "
    "console.log('IMG ' + im.alt.replace(/ /g, '_') + ' ' + im.naturalWidth + 'x' + im.naturalHeight); });</script>"
)


@pytest.fixture(scope="module")
def with_background(sim_take, tmp_path_factory):
    """The simulated take with a background part (12 DN everywhere), frameset 0 processed (fast preset,
    uncompressed)."""
    take, cams = sim_take
    d = tmp_path_factory.mktemp("report")
    bg_take = d / "take.h5"
    shutil.copy(take, bg_take)
    with h5py.File(bg_take, "r+") as f:
        for n in f["framesets"].attrs["cameras"]:
            f[f"background/{n}"] = np.full((2, *f[f"cameras/{n}/frames"].shape[1:]), 12, np.uint8)
    out = d / "density.h5"
    assert (
        main(
            [
                "process",
                str(bg_take),
                "--cameras",
                str(cams),
                "-o",
                str(out),
                "--preset",
                "fast",
                "--timesteps",
                "0",
                "--workers",
                "1",
                "--no-compress",
            ]
        )
        == 0
    )
    return bg_take, cams, out


def filters(ds) -> list[int]:
    """The HDF5 filter ids of a dataset (Fletcher-32 is built into HDF5: every reader decodes it)."""
    plist = ds.id.get_create_plist()
    return [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]


def test_process_and_evaluate_report_the_same_heldout_error(with_background, tmp_path, capsys):
    take, cams, density = with_background
    capsys.readouterr()
    assert (
        main(["evaluate", str(density), "--take", str(take), "--cameras", str(cams), "--png", str(tmp_path / "h.png")])
        == 0
    )
    printed = float(re.search(r"relative RMSE ([0-9.]+)", capsys.readouterr().out).group(1))
    with h5py.File(density) as f:
        stored = float(f["quality/heldout_rel_rmse"][0])
        prov = json.loads(f.attrs["provenance"])
        units = f["density"].attrs["units"]
        assert filters(f["density"]) == [h5py.h5z.FILTER_FLETCHER32]  # --no-compress: plain HDF5
    assert printed == pytest.approx(stored, abs=5e-5)  # the same function: equal to the printed 4 decimals
    assert "background" not in prov["parameters"]  # every camera used its images: no scalar beside them
    assert prov["background_used"]["val0"] == "mean of /background/val0 (2 frames)"
    assert units == "1"


def chromium_load(html_path: pathlib.Path, shot: pathlib.Path, size=(1200, 5000)) -> tuple[list[str], dict]:
    """Load a page (with PROBE appended) in headless Chromium; returns (other console messages, alt -> size)."""
    assert CHROMIUM is not None  # the module is skipped without it
    probe = html_path.with_name(html_path.stem + ".probe.html")
    probe.write_text(html_path.read_text().replace("</body>", PROBE + "</body>"))
    done = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--disable-gpu",
            "--no-sandbox",
            "--enable-logging=stderr",
            "--v=0",
            f"--screenshot={shot}",
            f"--window-size={size[0]},{size[1]}",
            "--virtual-time-budget=5000",
            probe.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    console = re.findall(r":CONSOLE[^\]]*\] \"(.*)\", source:", done.stderr)
    images = dict(m.split()[1:3] for m in console if m.startswith("IMG "))
    return [m for m in console if not m.startswith("IMG ")], images


@needs_chromium
def test_the_probe_sees_errors_and_broken_images(tmp_path):
    bad = tmp_path / "bad.html"
    bad.write_text(
        "<html><body><script>undefined_function();</script>"
        "<img alt='broken' src='data:image/png;base64,AAAA'></body></html>"
    )
    errors, images = chromium_load(bad, tmp_path / "bad.png", (300, 200))
    assert any("undefined_function" in e for e in errors) and images == {"broken": "0x0"}


@needs_chromium
def test_report_page_loads_cleanly_in_chromium(with_background, tmp_path):
    take, _, density = with_background
    out = tmp_path / "report.html"
    assert main(["report", str(take), str(density), "-o", str(out), "--turntable-frames", "4"]) == 0
    text = out.read_text()
    srcs = re.findall(r'src="([^"]*)"', text)
    assert srcs and all(s.startswith(("data:image/png;base64,", "data:image/gif;base64,")) for s in srcs)
    assert "href=" not in text and "<link" not in text  # nothing outside the page
    for title in (
        "Rig and cameras",
        "Held-out comparison",
        "Slices and maximum projections beside the truth",
        "Turntable",
        "Quality per timestep",
        "Provenance",
    ):
        assert f"<h2>{title}" in text, title
    gif = next(s for s in srcs if s.startswith("data:image/gif"))
    assert base64.b64decode(gif.split(",", 1)[1])[:6] == b"GIF89a"
    assert "mean of /background/val0 (2 frames)" in text  # the provenance, with the background used
    with h5py.File(density) as f:
        assert f"relative RMSE {f['quality/heldout_rel_rmse'][0]:.4f}" in text  # the stored figure
    errors, images = chromium_load(out, tmp_path / "shot.png")
    assert errors == []
    assert len(images) == len(srcs) and all(int(s.split("x")[0]) > 50 for s in images.values()), images
    shot = np.asarray(Image.open(tmp_path / "shot.png").convert("RGB"))
    dark = (shot.sum(axis=2) < 200).mean()  # the black backgrounds of renders, slices and comparisons
    assert len(np.unique(shot.reshape(-1, 3), axis=0)) > 500 and dark > 0.02


def test_report_bad_inputs_fail_in_one_line(with_background, tmp_path, capsys):
    take, _, density = with_background
    for argv, needle in (
        ([str(tmp_path / "none.h5")], "no such file"),
        ([str(take), str(take)], "not a firerig density file"),
        ([str(take), str(density), "-o", str(density)], "is the input"),
        ([str(take), "-o", str(tmp_path / "no" / "r.html")], "does not exist"),
    ):
        argv = argv if "-o" in argv else argv + ["-o", str(tmp_path / "r.html")]
        assert main(["report", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "r.html").exists()
