"""Plant detectors behind one interface: ``detect(rgb) -> list[Detection]``.

Registry (:func:`make_detector`):

- ``exg`` (default, no weights): excess green ``2g − r − b`` on chromatic coordinates, Otsu threshold
  (clamped), morphological opening/closing, connected components (OpenCV). A component is a *crop*
  when it lies on a crop line (the lines' column offset is found from the vegetation's column profile
  and the known row spacing, smoothed over frames) and is crop-sized; otherwise a *weed*.
- ``fcn``: the small fully convolutional crop/weed/soil network of :mod:`bonnbot_opt.perception.fcn`
  (weights from ``bonnbot-opt train-detector``), instances from connected components.
- ``maskrcnn``: only when torchvision is importable and a weights file is given (never in tests).

Images are RGB ``uint8`` ``(H, W, 3)``; boxes are pixels ``(x0, y0, x1, y1)`` with exclusive ends.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera
from bonnbot_opt.perception.types import Detection, Detector, box_of, check_image

log = logging.getLogger(__name__)


def components_to_detections(mask: np.ndarray, label: str, min_area: int, score: np.ndarray | None = None
                             ) -> list[Detection]:
    """Connected components (8-connected) of a binary mask as detections of class ``label``."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    out = []
    for i in range(1, n):
        x, y, w, h, a = (int(v) for v in stats[i])
        if a < min_area:
            continue
        s = 1.0 if score is None else float(score[lab[y:y + h, x:x + w] == i].mean())
        out.append(Detection((float(x), float(y), float(x + w), float(y + h)), label, s, float(a)))
    return out


class ExgDetector:
    """Excess-green segmentation + row-position/shape classification (see module doc).

    ``row_spacing_m`` is the crop-line spacing (corn 0.75, sugar beet 0.5); ``band_m`` the half-width of
    the crop band around each line; components of at least ``crop_min_area_m2`` inside a band are crops
    (``crop_edge_area_m2`` when they touch the top or bottom edge, i.e. are entering or leaving).

    Overlapping crops merge into one component; a crop component longer along the row than 1.2 ×
    ``crop_spacing_m`` (the in-row plant spacing; None disables this) is split at the valleys between
    the peaks of its vegetation profile along a 4 cm strip on the crop line (the stems, where the
    leaves meet), peaks at least 0.6 × the spacing apart."""

    name = "exg"

    def __init__(self, camera: PinholeCamera | None = None, *, row_spacing_m: float = 0.75, band_m: float = 0.09,
                 min_area_px: int = 30, crop_min_area_m2: float = 0.0035, crop_edge_area_m2: float = 0.0008,
                 otsu_clamp: tuple[float, float] = (0.08, 0.35), smoothing: float = 0.8,
                 crop_spacing_m: float | None = 0.16) -> None:
        self.camera = camera or PinholeCamera.d455()
        self.row_spacing_m = row_spacing_m
        self.band_m = band_m
        self.min_area_px = min_area_px
        self.crop_min_area_m2 = crop_min_area_m2
        self.crop_edge_area_m2 = crop_edge_area_m2
        self.otsu_clamp = otsu_clamp
        self.smoothing = smoothing
        self.crop_spacing_m = crop_spacing_m
        self._offset: float | None = None  # running estimate of the crop-line column phase (px)
        self._k3 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
        self._k5 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))

    def reset(self) -> None:
        """Forget the crop-line estimate (call at the start of a new row)."""
        self._offset = None

    def vegetation_mask(self, rgb: np.ndarray) -> np.ndarray:
        """Binary vegetation mask (uint8 0/1) from ExG + Otsu + opening/closing."""
        f = rgb.astype(np.float32)
        r, g, b = f[..., 0], f[..., 1], f[..., 2]
        exg = (2.0 * g - r - b) / (r + g + b + 1.0)
        e8 = np.clip((exg + 0.5) * 170.0, 0, 255).astype(np.uint8)
        thr, _ = cv2.threshold(e8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        lo, hi = ((self.otsu_clamp[0] + 0.5) * 170.0, (self.otsu_clamp[1] + 0.5) * 170.0)
        thr = min(max(thr, lo), hi)
        mask = (e8 > thr).astype(np.uint8)
        opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._k3)
        return cv2.morphologyEx(opened, cv2.MORPH_CLOSE, self._k5)

    def crop_lines(self, mask: np.ndarray) -> np.ndarray:
        """Columns (px) of the crop lines in this frame (updates the running phase estimate)."""
        cam = self.camera
        spacing = self.row_spacing_m * cam.fx / cam.height_m
        prof = mask.sum(axis=0).astype(np.float64)
        u = np.arange(mask.shape[1])
        if prof.sum() > 0:
            # circular mean of the vegetation's column phase with respect to the spacing
            ang = 2 * np.pi * u / spacing
            z = np.sum(prof * np.exp(1j * ang))
            phase = (np.angle(z) % (2 * np.pi)) * spacing / (2 * np.pi)
            if self._offset is None:
                self._offset = phase
            else:  # smooth on the circle
                d = (phase - self._offset + spacing / 2) % spacing - spacing / 2
                self._offset = (self._offset + (1 - self.smoothing) * d) % spacing
        off = self._offset if self._offset is not None else (cam.cx % spacing)
        k0 = math.floor((0 - off) / spacing) - 1
        k1 = math.ceil((mask.shape[1] - off) / spacing) + 1
        return np.array([off + k * spacing for k in range(k0, k1 + 1)])

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        check_image(rgb, self.camera.width, self.camera.height)
        mask = self.vegetation_mask(rgb)
        lines = self.crop_lines(mask)
        cam = self.camera
        px_m2 = (cam.height_m / cam.fx) * (cam.height_m / cam.fy)
        band_px = self.band_m * cam.fx / cam.height_m
        n, lab, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
        out: list[Detection] = []
        H = mask.shape[0]
        for i in range(1, n):
            x, y, w, h, a = (int(v) for v in stats[i])
            if a < self.min_area_px:
                continue
            # the plant's centre: its component's centroid is biased by long leaves; the box centre is
            # what the tracker uses, the centroid is what the row test uses
            cu = float(cent[i][0])
            near = float(np.min(np.abs(lines - cu))) <= band_px if len(lines) else False
            area_m2 = a * px_m2
            edge = y <= 0 or y + h >= H
            crop = near and (area_m2 >= self.crop_min_area_m2 or (edge and area_m2 >= self.crop_edge_area_m2))
            score = min(1.0, 0.5 + area_m2 / (2 * self.crop_min_area_m2)) if crop else min(1.0, 0.4 + a / 400)
            d = Detection((float(x), float(y), float(x + w), float(y + h)), "crop" if crop else "weed", score, float(a))
            if crop and self.crop_spacing_m and h > 1.2 * self.crop_spacing_m * cam.fy / cam.height_m:
                out.extend(self._split(d, lab == i, lines))
            else:
                out.append(d)
        return out

    def _split(self, d: Detection, comp: np.ndarray, lines: np.ndarray) -> list[Detection]:
        """Split a merged crop component along the row (see class doc)."""
        from scipy.ndimage import gaussian_filter1d
        from scipy.signal import find_peaks

        cam = self.camera
        ppm = cam.fx / cam.height_m
        sp = float(self.crop_spacing_m or 0.0) * ppm
        x0, y0, x1, y1 = (int(v) for v in d.box)
        lu = float(lines[np.argmin(np.abs(lines - 0.5 * (x0 + x1)))])
        s0, s1 = int(max(x0, lu - 0.02 * ppm)), int(min(x1, lu + 0.02 * ppm))
        sub = comp[y0:y1, x0:x1]
        if s1 <= s0:
            return [d]
        prof = gaussian_filter1d(comp[y0:y1, s0:s1].sum(axis=1).astype(float), 0.015 * ppm)
        peaks, _ = find_peaks(prof, distance=max(1.0, 0.6 * sp), prominence=0.15 * max(prof.max(), 1e-9))
        if len(peaks) < 2:
            return [d]
        cuts = [0] + [int((a + b) / 2) for a, b in zip(peaks[:-1], peaks[1:], strict=True)] + [y1 - y0]
        out = []
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            ys, xs = np.nonzero(sub[a:b])
            if len(ys) < self.min_area_px:
                continue
            out.append(Detection((float(x0 + xs.min()), float(y0 + a + ys.min()), float(x0 + xs.max() + 1),
                                  float(y0 + a + ys.max() + 1)), "crop", d.score, float(len(ys))))
        return out or [d]


# ------------------------------------------------------------------------------------------- registry

_REGISTRY: dict[str, Callable[..., Detector]] = {}


def register_detector(name: str) -> Callable[[Callable[..., Detector]], Callable[..., Detector]]:
    def deco(factory: Callable[..., Detector]) -> Callable[..., Detector]:
        _REGISTRY[name] = factory
        return factory

    return deco


@register_detector("exg")
def _make_exg(camera: PinholeCamera | None = None, **kw: Any) -> Detector:
    return ExgDetector(camera, **kw)


@register_detector("fcn")
def _make_fcn(camera: PinholeCamera | None = None, weights: str | None = None, **kw: Any) -> Detector:
    from bonnbot_opt.perception.fcn import FcnDetector

    if weights is None:
        raise InvalidInputError("weights", "the fcn detector needs a weights file (bonnbot-opt train-detector)")
    return FcnDetector.load(weights, camera=camera, **kw)


@register_detector("stems")
def _make_stems(camera: PinholeCamera | None = None, weights: str | None = None, **kw: Any) -> Detector:
    from bonnbot_opt.perception.stems import StemNetDetector

    return StemNetDetector.load(weights, camera=camera, **kw)


@register_detector("maskrcnn")
def _make_maskrcnn(camera: PinholeCamera | None = None, weights: str | None = None, **kw: Any) -> Detector:
    try:
        import torchvision  # noqa: F401
    except ImportError:
        raise InvalidInputError("detector", "maskrcnn needs torchvision, which is not installed") from None
    if weights is None:
        raise InvalidInputError("weights", "maskrcnn needs a weights file")
    return MaskRcnnDetector(weights, camera=camera, **kw)


def available_detectors() -> list[str]:
    return sorted(_REGISTRY)


def make_detector(name: str, camera: PinholeCamera | None = None, **kw: Any) -> Detector:
    """A detector by name (``exg``, ``fcn``, ``stems``, ``maskrcnn``); ``kw`` go to its constructor."""
    if name not in _REGISTRY:
        raise InvalidInputError("detector", f"unknown detector {name!r}; known: {', '.join(available_detectors())}")
    return _REGISTRY[name](camera, **kw)


class MaskRcnnDetector:
    """torchvision Mask R-CNN (2 classes + background) from a user-provided state dict. Optional."""

    name = "maskrcnn"

    def __init__(self, weights: str, camera: PinholeCamera | None = None, score_min: float = 0.5) -> None:
        import torch
        from torchvision.models.detection import maskrcnn_resnet50_fpn

        self.camera = camera
        self.score_min = score_min
        self.model = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=3)
        self.model.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        self.model.eval()

    def detect(self, rgb: np.ndarray) -> list[Detection]:  # pragma: no cover - needs torchvision
        import torch

        check_image(rgb)
        with torch.no_grad():
            t = torch.from_numpy(rgb).permute(2, 0, 1).float() / 255.0
            out = self.model([t])[0]
        dets = []
        for box, lab, sc in zip(out["boxes"].numpy(), out["labels"].numpy(), out["scores"].numpy(), strict=True):
            if sc >= self.score_min and lab in (1, 2):
                dets.append(Detection(box_of(box), "crop" if lab == 1 else "weed", float(sc)))
        return dets


@dataclass
class SimulatedDetector:
    """Detections made from ground-truth objects with an instance-segmentation error model — the
    stand-in for a trained Mask R-CNN (which cannot run here): a plant of visible area ``a`` pixels is
    missed with probability ``miss_large + (miss_small − miss_large)·exp(−(a − min_area)/scale_px)``;
    each box edge moves by N(0, ``jitter_frac``·size + 0.5 px); the label flips with ``flip_prob``;
    ``false_per_frame`` spurious small boxes appear per frame (Poisson). Deterministic given ``seed``."""

    name = "oracle"
    miss_small: float = 0.5
    miss_large: float = 0.03
    scale_px: float = 150.0
    jitter_frac: float = 0.04
    flip_prob: float = 0.03
    false_per_frame: float = 0.1
    min_area_px: int = 30
    width: int = 640
    height: int = 360
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def detect_objects(self, objects: list[Any]) -> list[Detection]:
        rng = self._rng
        out = []
        for o in objects:
            if o.area < self.min_area_px:
                continue
            p_miss = self.miss_large + (self.miss_small - self.miss_large) * math.exp(
                -(o.area - self.min_area_px) / self.scale_px)
            if rng.random() < p_miss:
                continue
            x0, y0, x1, y1 = (float(v) for v in o.box)
            w, h = x1 - x0, y1 - y0
            j = rng.normal(0, 1, 4) * (self.jitter_frac * np.array([w, h, w, h]) + 0.5)
            b = (max(0.0, x0 + j[0]), max(0.0, y0 + j[1]), min(self.width, x1 + j[2]), min(self.height, y1 + j[3]))
            if b[2] - b[0] < 1 or b[3] - b[1] < 1:
                continue
            label = o.cls if rng.random() >= self.flip_prob else ("weed" if o.cls == "crop" else "crop")
            out.append(Detection(b, label, float(rng.uniform(0.6, 1.0)), float(o.area)))
        for _ in range(rng.poisson(self.false_per_frame)):
            s = rng.uniform(5, 15)
            u, v = rng.uniform(0, self.width - s), rng.uniform(0, self.height - s)
            out.append(Detection((u, v, u + s, v + s), "weed", float(rng.uniform(0.3, 0.6)), s * s))
        return out


def oracle_detections(objects: list[Any], min_area_px: int = 30) -> list[Detection]:
    """Perfect detections from ground-truth :class:`~bonnbot_opt.perception.synth.FrameObject` s."""
    return [Detection(box_of(o.box), o.cls, 1.0, float(o.area)) for o in objects
            if o.area >= min_area_px]
