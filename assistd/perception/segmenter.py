"""The segmenter interface: one RGB-D frame in, object instances (mask + score) out.

The paper's parsing output D(I⁺) = {(b_k, m_k, s_k)}: a box, a mask and a confidence per
instance. Backends (``depth``: geometry, no weights; ``fastsam``: FastSAM through ultralytics)
implement :class:`Segmenter`; :func:`make_segmenter` picks one from the config and imports a
backend's heavy dependencies only when it is chosen.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from assistd.perception.table_plane import SceneGeometry, TablePlane
from assistd.types import Frame, Mask

if TYPE_CHECKING:
    from assistd.config import PerceptionConfig


@dataclass(frozen=True, slots=True, eq=False)
class Instance:
    """One segmented object: a full-frame boolean mask, its box and a confidence in [0, 1]."""

    mask: Mask
    score: float
    box: tuple[int, int, int, int]
    """x0, y0, x1, y1 of the mask, exclusive of x1/y1."""

    @classmethod
    def of(cls, mask: Mask, score: float) -> Instance:
        """An instance with its box measured from the mask."""
        return cls(mask, score, mask_box(mask))

    def with_parts(self, parts: Sequence[Instance], score: float | None = None) -> Instance:
        """This instance grown by the masks of ``parts`` (its own score unless given)."""
        mask = self.mask.copy()
        for part in parts:
            mask |= part.mask
        return Instance.of(mask, self.score if score is None else score)

    @property
    def area(self) -> int:
        x0, y0, x1, y1 = self.box
        return int(np.count_nonzero(self.mask[y0:y1, x0:x1]))


def mask_box(mask: Mask) -> tuple[int, int, int, int]:
    """x0, y0, x1, y1 of a mask, exclusive of x1/y1 (all zeros for an empty mask)."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return (0, 0, 0, 0)
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


def min_area_px(frame: Frame, min_object_m: float) -> int:
    """Half the pixels of the smallest object (``min_object_m`` square) at the far end of
    the table in view: smaller pieces are fragments or noise."""
    sample = frame.depth[::8, ::8]
    sample = sample[sample > 0]
    z = float(np.percentile(sample, 95)) * frame.depth_scale if sample.size else 1.0
    side_px = min_object_m * frame.intrinsics.fx / max(z, 0.1)
    return max(int(side_px * side_px * 0.5), 12)


class Segmenter(Protocol):
    """Segments the objects standing on the table in one frame.

    ``geometry`` is the frame's table plane and height map when the caller already has them
    (the parser measures them once and shares them); a segmenter measures them itself when
    it needs them and none is given.
    """

    name: str

    def segment(self, frame: Frame, geometry: SceneGeometry | None = None) -> list[Instance]:
        """Instances in no particular order; masks have the frame's shape."""
        ...


def make_segmenter(config: PerceptionConfig, prior: TablePlane) -> Segmenter:
    """The configured backend; ``prior`` is the calibrated table plane."""
    if config.backend == "fastsam":
        from assistd.perception.fastsam import FastSAMSegmenter

        return FastSAMSegmenter.from_config(config, prior)
    from assistd.perception.depth_segment import DepthSegmenter

    return DepthSegmenter.from_config(config, prior)
