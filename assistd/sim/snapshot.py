"""A picture of a scenario: rendered colour and colourised depth, side by side, as one PNG.

Used by ``assistd sim snapshot --scenario ... --out PNG`` and for the README's figure. Depth is
colourised as the RealSense viewer does by default (histogram-equalised, near = red end of the
"turbo" map); pixels without depth stay black, so the holes are visible.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import Calibration, load_default
from assistd.sim.render import Renderer
from assistd.sim.scenarios import get_scenario
from assistd.sim.sensor_noise import NoiseModel
from assistd.sim.world import display
from assistd.types import Frame

U8 = npt.NDArray[np.uint8]


def colorize_depth(depth: npt.NDArray[np.uint16]) -> U8:
    """Histogram-equalised turbo colouring of a depth image; 0 (no depth) is black."""
    valid = depth > 0
    out = np.zeros((*depth.shape, 3), np.uint8)
    if not valid.any():
        return out
    values = depth[valid]
    hist = np.bincount(values, minlength=int(values.max()) + 1).astype(np.float64)
    cdf = np.cumsum(hist)
    cdf /= cdf[-1]
    # Near is warm: invert so the nearest millimetres map to the top of the colour map.
    levels = np.rint((1.0 - cdf[values]) * 255).astype(np.uint8)
    mapped = cv2.applyColorMap(levels.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)
    out[valid] = mapped
    return out


def compose(frame: Frame, title: str = "") -> U8:
    """Colour | depth with short captions."""
    depth_img = colorize_depth(frame.depth)
    canvas = np.hstack((frame.color, depth_img))
    valid = frame.depth[frame.depth > 0]
    hole_pct = 100.0 * (1.0 - valid.size / frame.depth.size)
    captions = [
        (0, f"colour {frame.color.shape[1]}x{frame.color.shape[0]}  {title}"),
        (
            frame.color.shape[1],
            f"depth {int(valid.min()) if valid.size else 0}-{int(valid.max()) if valid.size else 0}"
            f" mm, equalised; no depth {hole_pct:.1f}% (black)",
        ),
    ]
    for x0, text in captions:
        cv2.rectangle(canvas, (x0, 0), (x0 + frame.color.shape[1] - 1, 20), (0, 0, 0), -1)
        cv2.putText(
            canvas, text, (x0 + 6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
            cv2.LINE_AA,
        )  # fmt: skip
    return canvas


def render_scenario(
    scenario_id: str,
    *,
    state: Literal["initial", "final"] = "final",
    calibration: Calibration | None = None,
    seed: int = 0,
    noise: NoiseModel | None = None,
) -> tuple[Frame, str]:
    """One frame of a scenario (after the human's actions by default) and a caption."""
    cal = calibration or load_default()
    scenario = get_scenario(scenario_id, cal)
    world = scenario.final_world() if state == "final" else scenario.initial_world()
    frame = Renderer(cal, seed=seed, noise=noise).render(world)
    lhs = "".join(display(s) for s in world.read())
    title = f"{scenario.id}: {lhs}  ({scenario.label})"
    return frame, title


def write_snapshot(
    scenario_id: str,
    out_png: Path | str,
    *,
    state: Literal["initial", "final"] = "final",
    calibration: Calibration | None = None,
    seed: int = 0,
    noise: NoiseModel | None = None,
    scale: float = 1.0,
) -> Path:
    """Render a scenario and write colour and colourised depth side by side to ``out_png``.

    ``scale`` < 1 shrinks the picture (area-averaged): sensor noise makes a full-size PNG
    about 0.8 MB, and 0.75 keeps a README figure under 500 kB.
    """
    frame, title = render_scenario(
        scenario_id, state=state, calibration=calibration, seed=seed, noise=noise
    )
    picture = compose(frame, title)
    if scale != 1.0:
        picture = cast(
            U8, cv2.resize(picture, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        )
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), picture, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"cannot write {out}")
    return out
