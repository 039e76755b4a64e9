"""Every expected error of firerig in one place (defined in recon.errors and beside the code they guard)."""

from calib.config import CalibError
from capture.base import CaptureError, CaptureTimeout
from capture.rig import RigError
from recon.errors import FirerigError, InputError, OptionError, OutputError, ResourceError

__all__ = [
    "FirerigError",
    "InputError",
    "OptionError",
    "OutputError",
    "ResourceError",
    "RigError",
    "CalibError",
    "CaptureError",
    "CaptureTimeout",
]
