"""Training the small FCN detector (:mod:`bonnbot_opt.perception.fcn`) on an SB20-layout data set.

``bonnbot-opt train-detector DATASET`` runs :func:`train_fcn`; :func:`label_map` turns a data set's COCO masks
into the net's per-pixel classes (0 soil, 1 crop, 2 weed). Kept apart from the net and its detector so that
reading a data set and detecting in an image do not depend on each other (DESIGN §2.2).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.io import atomic_write
from bonnbot_opt.perception.dataset import load_dataset
from bonnbot_opt.perception.fcn import CLASS_NAMES, SmallFCN, _normalise
from bonnbot_opt.perception.synth import category_class

log = logging.getLogger(__name__)


def label_map(ds: Any, i: int) -> np.ndarray:
    """Pixel labels (H, W) uint8 of image ``i`` of an :class:`~bonnbot_opt.perception.dataset.Sb20Dataset`."""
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
              threads: int | None = None,
              progress: Callable[[range], Iterable[int]] | None = None) -> dict[str, Any]:
    """Train :class:`SmallFCN` on ``dataset`` (a path or a loaded data set); save to ``out``. ``progress`` wraps
    the iteration range (a progress bar, from the CLI).

    Returns the training summary: final loss, per-class pixel IoU on ``valid`` (or ``train`` when the
    valid split is empty), iterations and seconds."""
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
    for it in (progress(range(iterations)) if progress is not None else range(iterations)):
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
