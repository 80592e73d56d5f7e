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
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.io import atomic_write
from bonnbot_opt.perception.camera import PinholeCamera
from bonnbot_opt.perception.detectors import Detection, check_image

log = logging.getLogger(__name__)

CLASS_NAMES = ("soil", "crop", "weed")


def _block(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class SmallFCN(nn.Module):
    """Encoder–decoder FCN with skips; input ``(N, 3, H, W)`` normalised RGB, output logits ``(N, 3, H, W)``."""

    def __init__(self, width: int = 16, n_classes: int = 3) -> None:
        super().__init__()
        w = width
        self.e1 = nn.Sequential(_block(3, w), _block(w, w))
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


def label_map(ds: Any, i: int) -> np.ndarray:
    """Pixel labels (H, W) uint8 of image ``i`` of an :class:`~bonnbot_opt.perception.dataset.Sb20Dataset`."""
    from bonnbot_opt.perception.synth import category_class

    H, W = ds.camera.height, ds.camera.width
    lab = np.zeros((H, W), np.uint8)
    anns = ds.annotations(i)
    if not anns:
        return lab
    masks = ds.masks(i)
    sup = {c["id"]: c.get("supercategory", "") for c in ds.coco.get("categories", [])}
    for a, m in zip(anns, masks, strict=True):
        cls = sup.get(a["category_id"]) or category_class(a["category_id"])
        lab[m] = 1 if cls == "crop" else 2
    return lab


def train_fcn(dataset: Any, out: str | os.PathLike[str], *, iterations: int = 400, batch: int = 8, crop: int = 128,
              lr: float = 3e-3, width: int = 16, seed: int = 0, max_images: int | None = None,
              threads: int | None = None) -> dict[str, Any]:
    """Train :class:`SmallFCN` on ``dataset`` (a path or a loaded data set); save to ``out``.

    Returns the training summary: final loss, per-class pixel IoU on ``valid`` (or ``train`` when the
    valid split is empty), iterations and seconds."""
    from bonnbot_opt.perception.dataset import load_dataset

    ds = load_dataset(dataset) if isinstance(dataset, (str, os.PathLike)) else dataset
    if iterations < 1 or batch < 1 or crop < 16:
        raise InvalidInputError("train-detector", "iterations >= 1, batch >= 1, crop >= 16")
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    scale = 0.5
    mu = np.asarray(ds.img_mu, np.float32)
    std = np.maximum(np.asarray(ds.img_std, np.float32), 1e-3)
    tr_idx = ds.split("train") if "train" in ds.image_sets else list(range(len(ds)))
    va_idx = ds.split("valid") if "valid" in ds.image_sets else []
    if not tr_idx:
        raise InvalidInputError("image_sets.train", "no training images")
    if max_images:
        tr_idx = tr_idx[:: max(1, len(tr_idx) // max_images)][:max_images]
        va_idx = va_idx[: max(1, max_images // 4)]

    def load(idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        xs, ys = [], []
        for i in idx:
            xs.append(_normalise(ds.rgb(i), mu, std, scale))
            lab = label_map(ds, i)
            ys.append(cv2.resize(lab, (xs[-1].shape[2], xs[-1].shape[1]), interpolation=cv2.INTER_NEAREST))
        return np.stack(xs), np.stack(ys).astype(np.int64)

    t0 = time.perf_counter()
    X, Y = load(tr_idx)
    n, _, h, w = X.shape
    c = min(crop, h, w)
    model = SmallFCN(width=width)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=iterations)
    freq = np.bincount(Y.ravel(), minlength=3).astype(np.float64) + 1.0
    weights = torch.tensor(np.clip((freq.sum() / freq) ** 0.5, 1.0, 20.0) / 1.0, dtype=torch.float32)
    loss_fn = nn.CrossEntropyLoss(weight=weights)
    model.train()
    loss_v = float("nan")
    for it in range(iterations):
        ii = rng.integers(0, n, batch)
        oy = rng.integers(0, h - c + 1, batch)
        ox = rng.integers(0, w - c + 1, batch)
        xb = np.stack([X[i, :, y:y + c, x:x + c] for i, y, x in zip(ii, oy, ox, strict=True)])
        yb = np.stack([Y[i, y:y + c, x:x + c] for i, y, x in zip(ii, oy, ox, strict=True)])
        flip = rng.random(batch) < 0.5
        xb[flip] = xb[flip][..., ::-1]
        yb[flip] = yb[flip][..., ::-1]
        xt, yt = torch.from_numpy(np.ascontiguousarray(xb)), torch.from_numpy(np.ascontiguousarray(yb))
        opt.zero_grad()
        loss = loss_fn(model(xt), yt)
        loss.backward()
        opt.step()
        sched.step()
        loss_v = float(loss.item())
        if (it + 1) % 50 == 0:
            log.info("fcn iteration %d/%d loss %.4f", it + 1, iterations, loss_v)
    model.eval()
    Xv, Yv = load(va_idx) if va_idx else (X[:4], Y[:4])
    with torch.inference_mode():
        pred = torch.cat([model(torch.from_numpy(Xv[i:i + 4])).argmax(1) for i in range(0, len(Xv), 4)]).numpy()
    iou = {}
    for k, name in enumerate(CLASS_NAMES):
        inter = np.sum((pred == k) & (Yv == k))
        union = np.sum((pred == k) | (Yv == k))
        iou[name] = round(float(inter / union), 4) if union else float("nan")
    meta = {"width": width, "scale": scale, "img_mu": [float(v) for v in mu], "img_std": [float(v) for v in std],
            "classes": list(CLASS_NAMES), "iterations": iterations, "dataset": str(ds.root)}
    outp = Path(out)
    with atomic_write(outp) as fh:
        torch.save({"state_dict": model.state_dict(), "meta": meta}, fh)
    return {"weights": str(outp), "iterations": iterations, "train_images": len(tr_idx), "valid_images": len(Xv),
            "final_loss": round(loss_v, 4), "valid_iou": iou, "seconds": round(time.perf_counter() - t0, 2),
            "parameters": int(sum(p.numel() for p in model.parameters()))}
