"""The rig file's ``[calibration]`` table: the chessboard and the world frame.

    [calibration]
    board = { corners = [9, 6], spacing_m = 0.03 }  # inner corners (width, height), square size (m)
    views = 60                 # simulated rigs: board poses that calib.simboard renders
    focal_estimate_px = 460.0  # seed focal length (default: the camera's focal_px, else its width)
    reference_view = 0         # the board view whose pose defines the world frame
    [calibration.world_from_board]   # that board's pose in the world (m): a levelled, vertical board
    origin = [x, y, z]         # board corner 0
    x_axis = [x, y, z]         # along the board's rows (level)
    y_axis = [0, 0, -1]        # along its columns (down): world z is then the board's -y

With no ``world_from_board`` the world frame is the reference board's own frame turned z up
(origin at corner 0, x along the rows, z = -y).
"""

from __future__ import annotations

import dataclasses
import tomllib

import mrcal
import numpy as np

from capture.rig import Rig, RigError
from recon.errors import FirerigError


class CalibError(FirerigError, ValueError):
    """Calibration input is unusable; the message is one line for the user."""


@dataclasses.dataclass(frozen=True)
class BoardSpec:
    """A chessboard: nx x ny inner corners, square size spacing (m)."""

    nx: int
    ny: int
    spacing: float

    def __post_init__(self):
        if self.nx < 3 or self.ny < 3 or self.spacing <= 0:
            raise CalibError(f"board: need at least 3x3 inner corners and spacing > 0, got {self}")
        if (self.nx + self.ny) % 2 == 0:
            raise CalibError(
                f"board {self.nx}x{self.ny}: use an odd+even corner count (e.g. 9x6) so that "
                "its orientation is unambiguous"
            )

    @classmethod
    def from_dict(cls, d: dict, where: str = "board") -> BoardSpec:
        try:
            (nx, ny), s = d["corners"], d["spacing_m"]
            return cls(int(nx), int(ny), float(s))
        except (KeyError, TypeError, ValueError):
            raise CalibError(f"{where}: expected corners = [nx, ny] and spacing_m, got {d!r}") from None

    def as_dict(self) -> dict:
        return {"corners": [self.nx, self.ny], "spacing_m": self.spacing}

    def points(self) -> np.ndarray:
        """Corner positions in the board frame, (ny, nx, 3) m; mrcal's ordering (x along rows)."""
        return mrcal.ref_calibration_object(self.nx, self.ny, self.spacing)


@dataclasses.dataclass
class CalibConfig:
    board: BoardSpec | None
    views: int
    reference_view: int
    focal_estimate_px: float | None
    Rt_world_board: np.ndarray | None  # (4, 3) pose of the reference board in the world, or None


def frame_from_axes(origin, x_axis, y_axis) -> np.ndarray:
    """Rt (4, 3) of a frame with the given origin and x, y axes (re-orthonormalized), in the parent frame."""
    x = np.asarray(x_axis, float)
    x /= np.linalg.norm(x)
    y = np.asarray(y_axis, float) - x * np.dot(x, y_axis)
    y /= np.linalg.norm(y)
    return np.vstack([np.stack([x, y, np.cross(x, y)], axis=1), np.asarray(origin, float)])


def calib_config(rig: Rig) -> CalibConfig:
    """Parse the ``[calibration]`` table of a rig (all keys optional)."""
    table = tomllib.loads(rig.text).get("calibration", {})
    where = f"{rig.path}: [calibration]"
    board = BoardSpec.from_dict(table["board"], f"{where} board") if "board" in table else None
    Rt = None
    if "world_from_board" in table:
        w = table["world_from_board"]
        try:
            o, x, y = (np.asarray(w[k], float) for k in ("origin", "x_axis", "y_axis"))
            assert o.shape == x.shape == y.shape == (3,)
        except (KeyError, AssertionError, TypeError, ValueError):
            raise RigError(f"{where} world_from_board needs origin, x_axis and y_axis 3-vectors") from None
        if abs(np.dot(x, y)) > 0.01 * np.linalg.norm(x) * np.linalg.norm(y):
            raise RigError(f"{where} world_from_board: x_axis and y_axis are not perpendicular")
        Rt = frame_from_axes(o, x, y)
    f = table.get("focal_estimate_px")
    return CalibConfig(
        board, int(table.get("views", 60)), int(table.get("reference_view", 0)), None if f is None else float(f), Rt
    )
