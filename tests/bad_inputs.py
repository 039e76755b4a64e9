"""Enumerate malformed inputs against the CLI and count who keeps the error contract (docs/errors.md).

    python -m tests.bad_inputs [--tree DIR] [--timeout S] [--only CLASS]

Builds small inputs (tests.reliability_fixtures) in a temporary folder, then runs each case through
`firerig` (pipeline.cli.main of DIR, default this tree; point it at another checkout to compare) in a
process of its own forked by tests.cli_server, under a timeout. A case passes when its outcome is the
expected one (exit 2 with exactly one `firerig: error:` line on stderr, or exit 0 where the input is valid),
with no traceback, no hang and every input file unchanged (sha256 before and after). Prints one line per
case and the counts per class.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

from tests import reliability_fixtures as fx

ROOT = pathlib.Path(__file__).resolve().parents[1]


def rig_variant(base: str, old: str, new: str) -> str:
    assert old in base, old
    return base.replace(old, new, 1)


def build_cases(d: pathlib.Path, inp: dict) -> list[tuple[str, str, list[str], str]]:
    """(class, name, argv, expect 'error' | 'ok' | 'either' | 'damage')."""
    rig, take, cams, dens = (str(inp[k]) for k in ("rig", "take", "cameras", "density"))
    out = d / "out"
    out.mkdir(exist_ok=True)
    o = lambda name: str(out / name)  # noqa: E731
    cases = []

    def add(cls, name, argv, expect="error"):
        cases.append((cls, name, [str(a) for a in argv], expect))

    # 1. output safety
    (d / "link.h5").symlink_to(take)
    os.link(take, d / "hard.h5")
    (d / "notes.png").write_text("my notes, not an image\n")
    add("output", "process -o take --force", ["process", take, "--cameras", cams, "-o", take, "--force"])
    add("output", "process -o take", ["process", take, "--cameras", cams, "-o", take])
    add(
        "output",
        "process -o symlink-to-take --force",
        ["process", take, "--cameras", cams, "-o", d / "link.h5", "--force"],
    )
    add(
        "output",
        "process -o hardlink-of-take --force",
        ["process", take, "--cameras", cams, "-o", d / "hard.h5", "--force"],
    )
    add("output", "process --log take", ["process", take, "--cameras", cams, "-o", o("p.h5"), "--log", take])
    add(
        "output",
        "process --log camera model",
        ["process", take, "--cameras", cams, "-o", o("p.h5"), "--log", f"{cams}/cam0.cameramodel"],
    )
    add("output", "render -o density", ["render", dens, "--turntable", "--frames", "1", "-o", dens])
    add(
        "output",
        "render -o a symlink to the take (.h5)",
        ["render", dens, "--turntable", "--frames", "1", "-o", d / "link.h5"],
    )
    add(
        "output",
        "render over a text file named .png",
        ["render", dens, "--turntable", "--frames", "1", "--size", "32x24", "-o", d / "notes.png"],
    )
    add("output", "evaluate --png take", ["evaluate", dens, "--take", take, "--cameras", cams, "--png", take])
    add("output", "record -o rig", ["record", rig, "--frames", "1", "-o", rig])
    add("output", "record -o density (another kind)", ["record", rig, "--frames", "1", "-o", dens])
    add("output", "sim-chessboard -o take", ["sim-chessboard", rig, "--views", "3", "-o", take])
    add("output", "inspect --plot density", ["inspect", dens, "--plot", dens])
    add(
        "output",
        "render into a missing folder",
        ["render", dens, "--turntable", "--frames", "1", "-o", d / "nowhere" / "r.png"],
    )
    add(
        "output",
        "render a valid turntable",
        ["render", dens, "--turntable", "--frames", "2", "--size", "32x24", "-o", o("ok.gif")],
        "ok",
    )

    # 2. rig files (record and sim-models: validated before any camera opens)
    variants = {
        "size zero": ("size = [48, 36]", "size = [0, 0]"),
        "size negative": ("size = [48, 36]", "size = [-48, 36]"),
        "size 200000 x 200000": ("size = [48, 36]", "size = [200000, 200000]"),
        "size a string": ("size = [48, 36]", 'size = "48x36"'),
        "frame_rate_hz = 0": ("frame_rate_hz = 100.0", "frame_rate_hz = 0"),
        "frame_rate_hz negative": ("frame_rate_hz = 100.0", "frame_rate_hz = -5.0"),
        "frame_rate_hz a string": ("frame_rate_hz = 100.0", 'frame_rate_hz = "fast"'),
        "frame_rate_hz nan": ("frame_rate_hz = 100.0", "frame_rate_hz = nan"),
        "no [sync]": ('[sync]\nmode = "software"\nframe_rate_hz = 100.0\nlost_after_s = 30.0\n', ""),
        "unknown [sync] key": ("lost_after_s = 30.0", "lost_after_s = 30.0\nframe_rte_hz = 3"),
        "unknown camera key": ("azimuth_deg = 60.0", "azimuth_deg = 60.0\nfocal = 3"),
        "mode bogus": ('mode = "software"', 'mode = "sometimes"'),
        "action key outside action mode": ("lost_after_s = 30.0", "lost_after_s = 30.0\naction_group_key = 1"),
        "action_group_mask 2^32": ('mode = "software"', 'mode = "action"\naction_group_mask = 4294967296'),
        "action_lead_ms 0": ('mode = "software"', 'mode = "action"\naction_lead_ms = 0.0'),
        "volume max < min": ("max = [0.16, 0.16, 0.48]", "max = [0.16, -0.5, 0.48]"),
        "volume 2-vector": ("min = [-0.16, -0.16, 0.0]", "min = [-0.16, -0.16]"),
        "not TOML": ("[sync]", "[sync"),
        "duplicate camera": ('name = "cam1"', 'name = "cam0"'),
        "unknown backend": ('backend = "sim"', 'backend = "webcam"'),
        "focal_px = 0": ("focal_px = 69.0", "focal_px = 0.0"),
        "scene shape zero": ("shape = [16, 16, 16]", "shape = [0, 16, 16]"),
        "camera without name": ('name = "cam1"\n', ""),
        "role bogus": ('role = "holdout"', 'role = "spare"'),
    }
    base = fx.TINY_RIG
    for name, (a, b) in variants.items():
        p = d / f"rig-{len(cases)}.toml"
        p.write_text(rig_variant(base, a, b))
        add("rig", f"record: {name}", ["record", p, "--frames", "1", "-o", o(f"r{len(cases)}.h5")])
    p = d / "rig-cameras-string.toml"
    p.write_text('cameras = "cam0"\n' + base[: base.index("[[cameras]]")])
    add("rig", "record: cameras a string", ["record", p, "--frames", "1", "-o", o("rcs.h5")])
    (d / "binary.toml").write_bytes(bytes(range(256)))
    add("rig", "record: a binary file", ["record", d / "binary.toml", "--frames", "1", "-o", o("rb.h5")])
    add("rig", "record: no such rig", ["record", d / "absent.toml", "--frames", "1", "-o", o("ra.h5")])
    free = d / "free-run.toml"
    free.write_text(rig_variant(base, 'mode = "software"', 'mode = "free-run"'))
    add("rig", "record: free-run simulated rig (valid)", ["record", free, "--frames", "2", "-o", o("free.h5")], "ok")

    # 3. truncated and damaged HDF5
    damaged = {
        "density cut at 50 %": fx.truncated(dens, d / "d50.h5", fraction=0.5),
        "density cut at 1 KiB": fx.truncated(dens, d / "d1k.h5", size=1024),
        "take cut at 50 %": fx.truncated(take, d / "t50.h5", fraction=0.5),
        "take cut at 1 KiB": fx.truncated(take, d / "t1k.h5", size=1024),
        "take, 4 KiB inverted mid-file": fx.flipped(take, d / "tflip.h5"),
        "density, 4 KiB inverted mid-file": fx.flipped(dens, d / "dflip.h5"),
        "empty file": fx.truncated(take, d / "empty.h5", size=0),
        "superblock only (48 B)": fx.truncated(take, d / "t48.h5", size=48),
    }
    for name, p in damaged.items():
        # inverted bytes that land in frame pixels or compressed density chunks (neither has a checksum) are
        # undetectable: exit 0 or 2 both keep the contract (no traceback, no hang, inputs unchanged)
        either = "inverted" in name
        add("hdf5", f"inspect: {name}", ["inspect", p], "either" if either else "error")
        if name.startswith("density"):
            exp = "either" if either else "error"
            add("hdf5", f"render: {name}", ["render", p, "--turntable", "--frames", "1", "-o", o(f"{p.stem}.png")], exp)
            add(
                "hdf5",
                f"evaluate: {name}",
                ["evaluate", p, "--take", take, "--cameras", cams, "--png", o(f"{p.stem}-e.png")],
                exp,
            )
            add("hdf5", f"process resume onto: {name}", ["process", take, "--cameras", cams, "-o", p])
        if name.startswith("take") and not either:
            add("hdf5", f"process: {name}", ["process", p, "--cameras", cams, "-o", o(f"{p.stem}-p.h5")])

    # 4. structure of takes, density files and camera models
    def take_edit(name, fn):
        return fx.edited_take(take, d / f"take-{name}.h5", fn)

    t_idx1d = take_edit("index1d", lambda f: fx.replace_dataset(f, "framesets/index", np.zeros(2, np.int64)))
    t_range = take_edit("range", lambda f: fx.replace_dataset(f, "framesets/index", np.full((2, 3), 7, np.int64)))
    t_norig = take_edit("norig", lambda f: f.attrs.__delitem__("rig"))
    t_float = take_edit("float", lambda f: fx.replace_dataset(f, "framesets/index", np.zeros((2, 3))))
    for name, p in (
        ("frameset index 1-D", t_idx1d),
        ("frameset index out of range", t_range),
        ("no rig attribute", t_norig),
        ("float frameset index", t_float),
    ):
        add("structure", f"inspect: take with {name}", ["inspect", p])
        add("structure", f"process: take with {name}", ["process", p, "--cameras", cams, "-o", o(f"{p.stem}.h5")])
    d3 = fx.edited_take(
        dens, d / "dens-3d.h5", lambda f: fx.replace_dataset(f, "density", np.zeros((2, 6, 6), np.float32))
    )
    dnan = fx.edited_take(dens, d / "dens-nan.h5", lambda f: fx.replace_dataset(f, "x", np.full(6, np.nan)))
    for name, p in (("3-D /density", d3), ("NaN x axis", dnan)):
        add("structure", f"inspect: density with {name}", ["inspect", p])
        add(
            "structure",
            f"render: density with {name}",
            ["render", p, "--turntable", "--frames", "1", "-o", o(f"{p.stem}.png")],
        )

    def zero_focal(m):
        import mrcal

        lens, intr = m.intrinsics()
        intr = intr.copy()
        intr[:2] = 0
        return mrcal.cameramodel(
            intrinsics=(lens, intr), imagersize=m.imagersize(), rt_cam_ref=m.extrinsics_rt_fromref()
        )

    c_zero = fx.model_folder(cams, d / "cams-zero-focal", zero_focal)
    c_miss = fx.model_folder(cams, d / "cams-missing", drop=["cam1"])
    c_garb = fx.model_folder(cams, d / "cams-garbage")
    (c_garb / "cam0.cameramodel").write_text("not a model {")
    c_empty = d / "cams-empty"
    c_empty.mkdir()
    for name, c in (
        ("zero focal length", c_zero),
        ("a camera without a model", c_miss),
        ("an unreadable model", c_garb),
        ("no models", c_empty),
        ("no such folder", d / "absent"),
    ):
        add("structure", f"process: cameras with {name}", ["process", take, "--cameras", c, "-o", o(f"c-{c.name}.h5")])

    # 5. options
    P = ["process", take, "--cameras", cams, "-o"]
    for name, extra in (
        ("--set k=abc", ["--set", "k=abc"]),
        ("--set blobs_per_ray=1e9", ["--set", "blobs_per_ray=1e9"]),
        ("--set bogus=1", ["--set", "bogus=1"]),
        ("--set solver=magic", ["--set", "solver=magic"]),
        ("--set refine_iterations=-3", ["--set", "refine_iterations=-3"]),
        ("--set k (no =)", ["--set", "k"]),
        ("--timesteps 5:9 (out of range)", ["--timesteps", "5:9"]),
        ("--timesteps -1", ["--timesteps", "-1"]),
        ("--timesteps abc", ["--timesteps", "abc"]),
        ("--workers 0", ["--workers", "0"]),
        ("--scheduler junk", ["--scheduler", "junk"]),
        ("--preset bogus", ["--preset", "bogus"]),
    ):
        add("options", f"process {name}", [*P, o(f"opt{len(cases)}.h5"), *extra])
    add(
        "options",
        "reconstruct --blobs-per-ray 1e9",
        ["reconstruct", take, "--cameras", cams, "-o", o("rc.h5"), "--blobs-per-ray", "1e9"],
    )
    add("options", "sim-chessboard --views 0", ["sim-chessboard", rig, "--views", "0", "-o", o("cb.h5")])
    add("options", "record --frames 0", ["record", rig, "--frames", "0", "-o", o("f0.h5")])
    add("options", "record --seconds -1", ["record", rig, "--seconds", "-1", "-o", o("s1.h5")])
    add("options", "record --seconds nan", ["record", rig, "--seconds", "nan", "-o", o("sn.h5")])
    add("options", "render --size 0x0", ["render", dens, "--turntable", "-o", o("s0.png"), "--size", "0x0"])
    add("options", "render --frames 0", ["render", dens, "--turntable", "-o", o("fr0.png"), "--frames", "0"])
    add("options", "render --fps 0", ["render", dens, "--turntable", "--frames", "1", "-o", o("fps.gif"), "--fps", "0"])
    add("options", "render -o .bmp", ["render", dens, "--turntable", "--frames", "1", "-o", o("x.bmp")])
    add(
        "options",
        "evaluate --timestep 99",
        ["evaluate", dens, "--take", take, "--cameras", cams, "--png", o("e99.png"), "--timestep", "99"],
    )
    add("options", "render -o DIR/ without --camera", ["render", dens, "--turntable", "-o", o("raw") + "/"])
    add("options", "evaluate --predict 0", ["evaluate", dens, "--take", take, "--cameras", cams, "--predict", "0"])
    add("options", "evaluate without --png or --predict", ["evaluate", dens, "--take", take, "--cameras", cams])
    for name, extra in (
        ("--set transport=-1", ["--set", "transport=-1"]),
        ("--set window=0", ["--set", "window=0"]),
        ("--set gains=maybe", ["--set", "gains=maybe"]),
        ("--set method=voxels --set pose_rounds=99", ["--set", "method=voxels", "--set", "pose_rounds=99"]),
    ):
        add("options", f"process {name}", ["process", take, "--cameras", cams, "-o", o(f"st{len(cases)}.h5"), *extra])
    add("options", "unknown command", ["frobnicate"])
    # 6. calibration from image folders
    imgs = d / "board-images"
    imgs.mkdir(exist_ok=True)
    (imgs / "a.jpg").write_text("not a jpeg\n")
    CI = ["calibrate", "-o", o("ci")]
    add("calib-images", "--images without --board", [*CI, "--images", f"a={imgs}", "--square", "0.02"])
    add("calib-images", "--board 9by6", [*CI, "--images", f"a={imgs}", "--board", "9by6", "--square", "0.02"])
    add("calib-images", "--square 0", [*CI, "--images", f"a={imgs}", "--board", "9x6", "--square", "0"])
    add(
        "calib-images",
        "--images missing folder",
        [*CI, "--images", f"a={d / 'nope'}", "--board", "9x6", "--square", "1"],
    )
    add("calib-images", "--images NAME= only", [*CI, "--images", "a=", "--board", "9x6", "--square", "1"])
    add("calib-images", "--images unreadable jpg", [*CI, "--images", f"a={imgs}", "--board", "9x6", "--square", "1"])
    add("calib-images", "--images and TAKE.h5", [*CI, take, "--images", f"a={imgs}", "--board", "9x6", "--square", "1"])
    add(
        "calib-images",
        "--images -o = the folder",
        ["calibrate", "-o", imgs, "--images", f"a={imgs}", "--board", "9x6", "--square", "1"],
    )
    add("calib-images", "--board without --images", ["calibrate", take, "-o", o("cb"), "--board", "9x6"])
    add("calib-images", "--every 0", [*CI, "--images", f"a={imgs}", "--board", "9x6", "--square", "1", "--every", "0"])
    # 7. the dashboard (only inputs refused before serving: a valid one serves until Ctrl-C)
    add("dashboard", "serve --folder /sys (unwritable)", ["serve", rig, "--folder", "/sys", "--port", "18471"])
    add("dashboard", "serve --folder missing", ["serve", rig, "--folder", d / "nope", "--port", "18471"])
    add("dashboard", "serve --port 0", ["serve", rig, "--folder", out, "--port", "0"])
    add("dashboard", "serve --token short", ["serve", rig, "--folder", out, "--port", "18471", "--token", "abc"])
    add("dashboard", "serve --saturation-warn 2", ["serve", rig, "--folder", out, "--saturation-warn", "2"])
    add("dashboard", "record --serve host:abc", ["record", rig, "--frames", "1", "-o", o("sv.h5"), "--serve", "h:abc"])
    add(
        "dashboard",
        "record --live-recon missing",
        ["record", rig, "--frames", "1", "-o", o("lr.h5"), "--live-recon", d / "nope"],
    )
    add(
        "dashboard",
        "record --live-recon take.h5",
        ["record", rig, "--frames", "1", "-o", o("lr.h5"), "--live-recon", take],
    )
    add(
        "dashboard",
        "record --live-every 0",
        ["record", rig, "--frames", "1", "-o", o("lr.h5"), "--live-recon", cams, "--live-every", "0"],
    )
    layout_cases(d, take, cams, dens, o, add)
    return cases


def layout_cases(d: pathlib.Path, take: str, cams: str, dens: str, o, add) -> None:
    """Issue 20's inputs: newer layouts, a damaged chunk, a take that is not the density's, an RGB take."""
    import shutil

    import h5py

    for name, src, value in (("take-v9.h5", take, 9), ("density-v9.h5", dens, 9)):
        shutil.copy(src, d / name)
        with h5py.File(d / name, "r+") as f:
            f.attrs["layout_version"] = value
    add("layouts", "inspect a take of a newer layout", ["inspect", d / "take-v9.h5"])
    add("layouts", "process a take of a newer layout", ["process", d / "take-v9.h5", "--cameras", cams, "-o", o("v9")])
    add(
        "layouts",
        "export a density of a newer layout",
        ["export", d / "density-v9.h5", "--format", "vti", "-o", o("e")],
    )
    shutil.copy(take, d / "damaged.h5")
    with h5py.File(d / "damaged.h5") as f:
        offset = f["cameras/cam0/frames"].id.get_chunk_info(0).byte_offset
    with open(d / "damaged.h5", "r+b") as fh:
        fh.seek(offset + 100)
        byte = fh.read(1)[0]
        fh.seek(offset + 100)
        fh.write(bytes([byte ^ 0xFF]))
    add("layouts", "verify a damaged chunk", ["verify", d / "damaged.h5"], "damage")
    add("layouts", "process a damaged chunk", ["process", d / "damaged.h5", "--cameras", cams, "-o", o("dmg.h5")])
    shutil.copy(take, d / "other-take.h5")
    with h5py.File(d / "other-take.h5", "r+") as f:
        f.attrs["take_id"] = "another take"
    add(
        "layouts",
        "evaluate another take",
        ["evaluate", dens, "--take", d / "other-take.h5", "--cameras", cams, "--png", o("m.png")],
    )
    add("layouts", "report another take", ["report", d / "other-take.h5", dens, "-o", o("m.html")])
    shutil.copy(take, d / "rgb-take.h5")
    with h5py.File(d / "rgb-take.h5", "r+") as f:  # the same take in RGB (channels equal)
        for name in f["framesets"].attrs["cameras"]:
            key = f"cameras/{name}/frames"
            grey = f[key][()]
            del f[key]
            f.create_dataset(key, data=np.repeat(grey[..., None], 3, axis=-1), chunks=(1, *grey.shape[1:], 3))
    argv = ["evaluate", dens, "--take", d / "rgb-take.h5", "--cameras", cams, "--png", o("rgb.png"), "--force"]
    add("layouts", "evaluate a grey density with an RGB take --force", argv)
    add(
        "layouts",
        "render a channel of a grey density",
        ["render", dens, "--turntable", "--channel", "red", "-o", o("c.gif")],
    )


class Runner:
    """tests.cli_server for `tree`: one interpreter, a fork per case (bounded by `timeout`)."""

    def __init__(self, tree: pathlib.Path):
        self.p = subprocess.Popen(
            [sys.executable, str(ROOT / "tests" / "cli_server.py"), str(tree)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(tree)},
        )

    def __call__(self, argv, timeout: float) -> tuple[int | None, str]:
        assert self.p.stdin is not None and self.p.stdout is not None  # both are PIPEs
        self.p.stdin.write(json.dumps([argv, timeout]) + "\n")
        self.p.stdin.flush()
        return tuple(json.loads(self.p.stdout.readline()))

    def close(self):
        assert self.p.stdin is not None
        self.p.stdin.close()
        self.p.wait()


def verdict(expect: str, rc, err: str, changed: list[str]) -> str:
    if rc is None:
        return "HANG"
    if "Traceback" in err:
        return "TRACEBACK"
    if changed:
        return "INPUT CHANGED " + ",".join(changed)
    lines = [ln for ln in err.splitlines() if ln.startswith("firerig: error:")]
    if expect == "error":
        if rc == 0:
            return "ACCEPTED"
        if rc != 2 or len(lines) != 1:
            return f"EXIT {rc}, {len(lines)} error lines"
        return "pass"
    if expect == "either" and rc == 2 and len(lines) == 1:
        return "pass"
    if expect == "damage":  # firerig verify: exit 1 and a report, no error line
        return "pass" if rc == 1 and not lines else f"EXIT {rc}, {len(lines)} error lines"
    return "pass" if rc == 0 else f"REFUSED (exit {rc})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", default=str(ROOT), help="checkout whose pipeline.cli runs (default: this one)")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per case before it counts as a hang")
    ap.add_argument("--only", help="run only this class")
    ap.add_argument("--dir", help="folder for the inputs (default: a temporary one)")
    a = ap.parse_args(argv)
    from pipeline.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        d = pathlib.Path(a.dir or tmp)
        inp = fx.make_inputs(d / "inputs", cli)
        cases = build_cases(d / "inputs", inp)
        counts: collections.defaultdict[str, list[int]] = collections.defaultdict(lambda: [0, 0])
        files = [p for p in (d / "inputs").rglob("*") if p.is_file() and "out" not in p.relative_to(d / "inputs").parts]
        pristine = {p: p.read_bytes() for p in files if not p.is_symlink()}
        run_case = Runner(pathlib.Path(a.tree))
        for cls, name, args, expect in cases:
            if a.only and cls != a.only:
                continue
            before = {p: fx.sha(p) for p in files}
            rc, err = run_case(args, a.timeout)
            changed = [p.name for p in files if fx.sha(p) != before[p]]
            for p in files:  # restore what a failing tree changed, in place (hard links stay linked)
                if p.name in changed and not p.is_symlink():
                    with open(p, "wb") as fh:
                        fh.write(pristine[p])
            v = verdict(expect, rc, err, changed)
            counts[cls][v == "pass"] += 1
            last = err.strip().splitlines()[-1][:110] if err.strip() else ""
            print(f"{'PASS' if v == 'pass' else 'FAIL'}  {cls:9s} {name:48s} {v:12s} {last}", flush=True)
        run_case.close()
        total = [sum(c[0] for c in counts.values()), sum(c[1] for c in counts.values())]
        for cls, (bad, good) in counts.items():
            print(f"{cls:9s} {good}/{good + bad} keep the contract")
        print(f"all       {total[1]}/{sum(total)} keep the contract (tree {a.tree})")
    return 0 if total[0] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
