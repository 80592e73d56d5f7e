"""What every detector speaks: :class:`Detection`, the :class:`Detector` protocol, the image check.

The detectors (:mod:`~bonnbot_opt.perception.detectors`, :mod:`~bonnbot_opt.perception.fcn`), the data set
reader (:mod:`~bonnbot_opt.perception.dataset`), the trackers and the metrics share these types; keeping them
apart from any detector's code is what keeps the perception modules free of import cycles (DESIGN §2.2).
Images are RGB ``uint8`` ``(H, W, 3)``; boxes are pixels ``(x0, y0, x1, y1)`` with exclusive ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bonnbot_opt.errors import InvalidInputError


def box_of(values: Any) -> tuple[float, float, float, float]:
    """Four numbers ``(x0, y0, x1, y1)`` (pixels) as floats."""
    x0, y0, x1, y1 = (float(v) for v in values)
    return x0, y0, x1, y1


@dataclass
class Detection:
    """One detected plant: ``box`` (x0, y0, x1, y1) in pixels, ``label`` ``"crop"``/``"weed"``, a
    ``score`` in [0, 1] and the component's ``area`` (pixels)."""

    box: tuple[float, float, float, float]
    label: str
    score: float = 1.0
    area: float = 0.0

    @property
    def centre(self) -> tuple[float, float]:
        return (0.5 * (self.box[0] + self.box[2]), 0.5 * (self.box[1] + self.box[3]))

    @property
    def size(self) -> tuple[float, float]:
        return (self.box[2] - self.box[0], self.box[3] - self.box[1])


class Detector(Protocol):
    name: str

    def detect(self, rgb: np.ndarray) -> list[Detection]: ...


def check_image(rgb: np.ndarray, width: int | None = None, height: int | None = None, what: str = "image") -> None:
    """Raise ``InvalidInputError`` unless ``rgb`` is an ``(H, W, 3)`` uint8 image of the expected size."""
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        shape = getattr(rgb, "shape", None)
        raise InvalidInputError(what, f"expected an (H, W, 3) uint8 RGB image, got shape {shape}")
    if width is not None and height is not None and (rgb.shape[1], rgb.shape[0]) != (width, height):
        raise InvalidInputError(what, f"expected {width}x{height} pixels, got {rgb.shape[1]}x{rgb.shape[0]}")
