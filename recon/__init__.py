"""recon: physics and mathematics of fire reconstruction (thesis ch. 5). Knows nothing of files or drivers."""
from .api import Reconstruction, reconstruct
from .geometry import Volume

__all__ = ["reconstruct", "Reconstruction", "Volume"]
