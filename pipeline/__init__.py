"""pipeline: takes -> density sequences (HDF5), on local workers or a Dask cluster, and what reads them.

    process_take(take, cameras, out, ...) every timestep of a take -> a density file (resumable; process.run)
    DensityWriter, DensityFile            the density layout, written and read (its one owner)
    export_density(density, fmt, out)     VTK, XDMF, NRRD, OME-TIFF, OME-Zarr (export.export)
    render(...), import_take(...)         images of a density file; a take from videos or image folders
    verify_file(path), inspect_file(path) integrity and a summary of any firerig file (verify.verify)
    main(argv)                            the `firerig` command line (pipeline.commands: one module each)

Names resolve on first use (PEP 562): importing the package loads nothing, so that pipeline.cli can pin
BLAS threads before numpy loads. (The face's names differ from the modules' - pipeline.process is the
module, pipeline.process_take its entry - as a submodule, once imported, is an attribute of the package.)
"""

from __future__ import annotations

import importlib
from typing import Any

_FACE = {
    "process_take": ("process", "run"),
    "DensityWriter": ("density", "DensityWriter"),
    "DensityFile": ("density", "DensityFile"),
    "export_density": ("export", "export"),
    "render": ("rendering", "render"),
    "import_take": ("importing", "import_take"),
    "verify_file": ("verify", "verify"),
    "inspect_file": ("inspection", "inspect_file"),
    "main": ("cli", "main"),
}
__all__ = list(_FACE)


def __getattr__(name: str) -> Any:
    if name not in _FACE:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    module, attr = _FACE[name]
    return getattr(importlib.import_module(f".{module}", __name__), attr)
