"""The monitor's default region of interest: the calibrated workspace envelope, in pixels."""

from __future__ import annotations

import numpy as np

from assistd.events.activity import Roi
from assistd.geometry.calibration import Calibration
from assistd.geometry.calibration_schema import BoxEnvelope
from assistd.types import Intrinsics

HAND_HEIGHT_M = 0.10
"""How far above the table the region reaches: a hand carrying a block stays below this."""


def workspace_roi(calibration: Calibration, intrinsics: Intrinsics) -> Roi:
    """Bounding rectangle of the envelope's footprint, from the table up to HAND_HEIGHT_M."""
    envelope = calibration.workspace.envelope
    if isinstance(envelope, BoxEnvelope):
        (x0, y0, _), (x1, y1, _) = envelope.min, envelope.max
        footprint = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    else:
        footprint = list(envelope.polygon)
    z0 = calibration.table_z
    corners = np.array([(x, y, z) for x, y in footprint for z in (z0, z0 + HAND_HEIGHT_M)])
    uv, depth = calibration.base_to_pixel(corners, intrinsics)
    uv = uv[depth > 0]
    if len(uv) == 0:
        return (0, 0, intrinsics.width, intrinsics.height)
    u0, v0 = np.floor(uv.min(axis=0)).astype(int)
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int)
    return (
        int(np.clip(u0, 0, intrinsics.width - 1)),
        int(np.clip(v0, 0, intrinsics.height - 1)),
        int(np.clip(u1, 1, intrinsics.width)),
        int(np.clip(v1, 1, intrinsics.height)),
    )
