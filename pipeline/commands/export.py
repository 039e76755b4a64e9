"""`firerig export DENSITY --format F -o PATH` (pipeline.export)."""

from __future__ import annotations

from pipeline.export import FORMATS, export
from pipeline.timesteps import parse_timesteps as _timesteps


def run(args) -> int:
    files = export(args.density, args.format, args.output, args.timesteps, args.force)
    what = "one Zarr store" if args.format == "zarr" else f"{len(files)} file{'s' * (len(files) > 1)}"
    print(f"export: wrote {args.format} to {args.output} ({what})")
    return 0


def register(sub) -> None:

    p = sub.add_parser("export", help="export a density file to VTK (.vti/.pvd), XDMF, NRRD, OME-TIFF or OME-Zarr")
    p.add_argument("density")
    p.add_argument(
        "--format",
        required=True,
        choices=FORMATS,
        help="vti (ParaView), xdmf (ParaView, VisIt), nrrd (3D Slicer), tiff (OME-TIFF: Fiji, napari), "
        "zarr (OME-Zarr: napari, xarray); vdb (Blender, Houdini) needs an OpenVDB binding, absent here",
    )
    p.add_argument(
        "-o", "--output", required=True, help="folder of the files (vti, xdmf, nrrd, tiff) or the .zarr store"
    )
    p.add_argument("--timesteps", type=_timesteps, default=None, help="A:B or N, of the stored timesteps")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.set_defaults(func=run)
