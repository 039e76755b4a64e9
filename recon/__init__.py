"""recon: physics and mathematics of fire reconstruction (thesis ch. 5). Knows nothing of files or drivers."""

from .api import Reconstruction, reconstruct
from .geometry import Volume
from .options import ReconOptions
from .spacetime import VoxelResult, reconstruct_sequence
from .twoview import TwoViewReconstruction, reconstruct_two_view

__all__ = [
    "reconstruct",
    "Reconstruction",
    "ReconOptions",
    "Volume",
    "reconstruct_two_view",
    "TwoViewReconstruction",
    "reconstruct_sequence",
    "VoxelResult",
]
