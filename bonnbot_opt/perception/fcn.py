"""A small fully convolutional crop/weed/soil segmentation network (torch, CPU) and its detector.

The net works on the frame at half resolution (320×180 for 640×360): a 4-level encoder (strides 1, 2,
4 with dilated context at 1/4), a decoder with skip connections, 3 output classes (0 soil, 1 crop,
2 weed); about 50 k parameters. Instances are connected components of each class mask at full
resolution (after a small closing). :func:`train_fcn` trains on an SB20-layout data set's ``train``
split (labels from the COCO masks) with random crops, Adam and class-weighted cross entropy, and
reports pixel IoU per class on the ``valid`` split; weights are saved with ``torch.save`` (a dict of
tensors and plain metadata, loadable with ``weights_only=True``).
"""

from __future__ import annotations

import logging
import os
import pickle
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera
from bonnbot_opt.perception.types import Detection, check_image

log = logging.getLogger(__name__)

CLASS_NAMES = ("soil", "crop", "weed")


def _block(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class SmallFCN(nn.Module):
    """Encoder–decoder FCN with skips; input ``(N, 3, H, W)`` normalised RGB, output ``(N, n_classes, H/s, W/s)``
    logits for a first-stage stride ``s`` (``first_stride``; 1: one output per input pixel). The ``stems`` net
    (:class:`~bonnbot_opt.perception.stems.StemNet`) is this body with stride 2 and its own output channels."""

    def __init__(self, width: int = 16, n_classes: int = 3, *, first_stride: int = 1) -> None:
        super().__init__()
        w = width
        self.e1 = nn.Sequential(_block(3, w, stride=first_stride), _block(w, w))
        self.e2 = nn.Sequential(_block(w, 2 * w, stride=2), _block(2 * w, 2 * w))
        self.e3 = nn.Sequential(_block(2 * w, 3 * w, stride=2), _block(3 * w, 3 * w, dilation=2),
                                _block(3 * w, 3 * w, dilation=4))
        self.d2 = _block(3 * w + 2 * w, 2 * w)
        self.d1 = _block(2 * w + w, w)
        self.head = nn.Conv2d(w, n_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f1 = self.e1(x)
        f2 = self.e2(f1)
        f3 = self.e3(f2)
        u2 = nn.functional.interpolate(f3, size=f2.shape[-2:], mode="bilinear", align_corners=False)
        g2 = self.d2(torch.cat([u2, f2], 1))
        u1 = nn.functional.interpolate(g2, size=f1.shape[-2:], mode="bilinear", align_corners=False)
        g1 = self.d1(torch.cat([u1, f1], 1))
        return self.head(g1)


def _normalise(rgb: np.ndarray, mu: np.ndarray, std: np.ndarray, scale: float) -> np.ndarray:
    small = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale != 1 else rgb
    x = (small.astype(np.float32) / 255.0 - mu) / std
    return np.ascontiguousarray(x.transpose(2, 0, 1))


class FcnDetector:
    """Detector on top of a trained :class:`SmallFCN` (see module doc)."""

    name = "fcn"

    def __init__(self, model: SmallFCN, meta: dict[str, Any], camera: PinholeCamera | None = None,
                 min_area_px: int = 30) -> None:
        self.model = model.eval()
        self.meta = meta
        self.camera = camera
        self.mu = np.asarray(meta.get("img_mu", [0.5] * 3), np.float32)
        self.std = np.maximum(np.asarray(meta.get("img_std", [0.25] * 3), np.float32), 1e-3)
        self.scale = float(meta.get("scale", 0.5))
        self.min_area_px = min_area_px
        self._k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))

    @classmethod
    def load(cls, path: str | os.PathLike[str], camera: PinholeCamera | None = None, **kw: Any) -> FcnDetector:
        p = Path(path)
        if not p.is_file():
            raise InvalidInputError("weights", f"file not found: {p}")
        try:
            blob = torch.load(p, map_location="cpu", weights_only=True)
            meta = dict(blob["meta"])
            model = SmallFCN(width=int(meta.get("width", 16)))
            model.load_state_dict(blob["state_dict"])
        except (KeyError, RuntimeError, ValueError, TypeError, EOFError, pickle.UnpicklingError) as exc:
            raise InvalidInputError(str(p), f"not fcn weights from train-detector ({type(exc).__name__})") from None
        return cls(model, meta, camera, **kw)

    def segment(self, rgb: np.ndarray) -> np.ndarray:
        """Class map (H, W) uint8: 0 soil, 1 crop, 2 weed, at the input's resolution."""
        x = torch.from_numpy(_normalise(rgb, self.mu, self.std, self.scale))[None]
        with torch.inference_mode():
            lab = self.model(x)[0].argmax(0).numpy().astype(np.uint8)
        return cv2.resize(lab, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_NEAREST)

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        if self.camera is not None:
            check_image(rgb, self.camera.width, self.camera.height)
        else:
            check_image(rgb)
        lab = self.segment(rgb)
        veg = cv2.morphologyEx((lab > 0).astype(np.uint8), cv2.MORPH_CLOSE, self._k)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(veg, connectivity=8)
        out = []
        for i in range(1, n):
            x, y, w, h, a = (int(v) for v in stats[i])
            if a < self.min_area_px:
                continue
            sub = lab[y:y + h, x:x + w][comp[y:y + h, x:x + w] == i]
            n_crop, n_weed = int(np.sum(sub == 1)), int(np.sum(sub == 2))
            label = "crop" if n_crop >= n_weed else "weed"
            score = max(n_crop, n_weed) / max(n_crop + n_weed, 1)
            out.append(Detection((float(x), float(y), float(x + w), float(y + h)), label, float(score), float(a)))
        return out
