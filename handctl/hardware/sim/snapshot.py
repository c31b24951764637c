"""How a snapshot of the simulated hand is framed, and the scale its PNG carries.

Kept apart from :mod:`handctl.hardware.sim.backend` so that the grasp command (validating
``--snapshot-framing``) and the batch report (reading a stored snapshot's scale) need not
import PyBullet.

Two framings:

* ``auto``: each snapshot's camera is moved in until its hand and object fill the picture, so
  a small sphere and a tall bottle fill it alike; for one picture of one grasp.
* ``fixed``: one camera per hand profile, placed from the hand alone (its open and closed
  poses, and the space any object it can take occupies), so every object and hand pose is
  drawn at one scale; for pictures to be compared side by side.

A snapshot's PNG carries its framing and its scale (mm per pixel at the hand's centre) as
text chunks, so a report can tell pictures at one scale from pictures framed on their own,
including those stored before the scale was written (none: framed on their own).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Literal, cast

from handctl.errors import HandctlError

Framing = Literal["auto", "fixed"]
FRAMINGS: tuple[Framing, ...] = ("auto", "fixed")

FRAMING_KEY = "handctl-framing"
"""PNG text chunk naming the snapshot's framing (one of :data:`FRAMINGS`)."""
SCALE_KEY = "handctl-mm-per-px"
"""PNG text chunk: millimetres per pixel at the depth of the hand's centre."""


@dataclass(frozen=True)
class SnapshotScale:
    """A snapshot's framing and scale: ``mm_per_px`` at the depth of the hand's centre (parts
    of the scene nearer the camera are drawn a little larger, farther ones smaller)."""

    framing: Framing
    mm_per_px: float


def parse_framing(value: str, *, what: str = "--snapshot-framing") -> Framing:
    """``value`` as a framing name (case-insensitive); anything else is one line naming it."""
    name = value.strip().lower()
    if name not in FRAMINGS:
        raise HandctlError(f"{what} {value!r} is not a framing; allowed: {', '.join(FRAMINGS)}")
    return cast(Framing, name)


def png_text(scale: SnapshotScale) -> dict[str, str]:
    """The PNG text chunks that record ``scale`` (for ``matplotlib.image.imsave``)."""
    return {FRAMING_KEY: scale.framing, SCALE_KEY: f"{scale.mm_per_px:.6g}"}


def read_scale(png: bytes) -> SnapshotScale | None:
    """The framing and scale a snapshot PNG carries; None for a PNG without them (stored
    before snapshots recorded their scale) or with values that do not parse."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(png)) as img:
            text = dict(getattr(img, "text", {}))
    except (OSError, ValueError):
        return None
    framing = text.get(FRAMING_KEY, "")
    try:
        mm_per_px = float(text.get(SCALE_KEY, ""))
    except ValueError:
        return None
    if framing not in FRAMINGS or not (math.isfinite(mm_per_px) and mm_per_px > 0):
        return None
    return SnapshotScale(cast(Framing, framing), mm_per_px)


def scale_bar_mm(mm_per_px: float, width_px: int, *, share: float = 0.25) -> float:
    """A round length (mm: 1, 2 or 5 times a power of ten) for a scale bar close to, and not
    longer than, ``share`` of a picture ``width_px`` pixels wide at ``mm_per_px``."""
    most = mm_per_px * width_px * share
    power = 10.0 ** math.floor(math.log10(most))
    return max(step * power for step in (1.0, 2.0, 5.0) if step * power <= most)


__all__ = [
    "FRAMINGS",
    "FRAMING_KEY",
    "SCALE_KEY",
    "Framing",
    "SnapshotScale",
    "parse_framing",
    "png_text",
    "read_scale",
    "scale_bar_mm",
]
