"""``stems``: a small learned detector of plant stems and their class (torch, CPU), trained on synthetic rows.

The sprayer aims at a weed's stem, not at the centre of its box (a grass tuft's box centre lies ~4 cm from its
stem, more than the 2.5 cm footprint radius), so the net predicts stem *keypoints*, CenterNet-style:

- input: the RGB frame at half resolution (320×180 for 640×360), normalised;
- a 3-level encoder (strides 2, 4, 8 of the input; dilated context at the deepest) and a decoder with skips back
  to 1/2 of the input (1/4 of the frame: 160×90, 8.8 mm per cell at 0.78 m);
- 6 output channels per cell: two stem heatmaps (crop, weed; sigmoid), the stem's sub-cell offset (2) and the
  plant's visible box size (log w, log h in frame pixels; 2). About 100 k parameters (width 16).

Decoding: a cell is a stem when its heatmap is a 5×5 local maximum (±1.8 cm; stems are ≥ 3 cm apart) above
``threshold`` (0.3) and the larger of the two classes there; its stem pixel is the cell centre plus the offset;
its detection box is the predicted size centred on the stem (so the tracker's box centre is the stem and the box
is the plant's size, as for the ``truth`` detector). A weed peak that is a stronger weed's blade tip is dropped
(:func:`leaf_peaks`, DESIGN §12).

Training (:func:`train_stems`): frames of synthetic rows (both crops, several seeds; the generator knows each
plant's stem), targets a Gaussian (σ = 1 cell) per visible plant (≥ 30 px) on its class's heatmap, offset and
size at its cell; penalty-reduced focal loss on the heatmaps and L1 on offset and size at the stems; Adam,
random crops and flips. :data:`TRAINING` is the exact recipe of the committed weights (``weights/stems.pt``,
loadable with ``torch.load(weights_only=True)``); ``bonnbot-opt train-stems`` reruns it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera
from bonnbot_opt.perception.fcn import SmallFCN
from bonnbot_opt.perception.metrics import DetectionScore
from bonnbot_opt.perception.stems_recipe import TRAINING, StemTraining
from bonnbot_opt.perception.types import Detection, check_image

log = logging.getLogger(__name__)

#: the committed weights (trained by :data:`TRAINING`)
WEIGHTS = Path(__file__).with_name("weights") / "stems.pt"
CLASSES = ("crop", "weed")
_MU = np.array([0.45, 0.42, 0.33], np.float32)
_STD = np.array([0.15, 0.15, 0.15], np.float32)
_STRIDE = 4  # frame pixels per output cell
#: the leaf rule (:func:`leaf_peaks`; DESIGN §12): its reach, a fraction of the stronger plant's predicted visible
#: size, and the score ratio below which a peak within it is a leaf (tuned on rows 7101/7102 and lanes 0–2)
LEAF_REACH = 1.0
LEAF_RATIO = 0.7
#: two crop peaks closer than this (m, on the ground) are one plant (DESIGN §12): crops are sown 16–20 cm apart in
#: the row (the generator's neighbours ≥ 8 cm at 3σ); a corn plant's leaf junction can peak 2–5 cm from its stem.
#: Chosen among 4/6/8 cm on the monitoring rows of seed 50
CROP_RADIUS = 0.06


class StemNet(SmallFCN):
    """Input ``(N, 3, H, W)`` (the half-resolution frame, normalised); output ``(N, 6, H/2, W/2)``: crop and weed
    stem logits, stem offset (cells), log box size (frame pixels). The body is :class:`SmallFCN`'s with a strided
    first stage (its layers and their order, hence a seed's initial weights and the committed state, unchanged)."""

    def __init__(self, width: int = 16) -> None:
        super().__init__(width, 6, first_stride=2)
        with torch.no_grad():
            self.head.bias[:2].fill_(-2.2)  # prior: stems are rare (CenterNet's initialisation)


def _input(rgb: np.ndarray) -> np.ndarray:
    small = cv2.resize(rgb, (rgb.shape[1] // 2, rgb.shape[0] // 2), interpolation=cv2.INTER_AREA)
    x = (small.astype(np.float32) / 255.0 - _MU) / _STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


class StemNetDetector:
    """The ``stems`` detector (module docstring): ``detect(rgb)`` → :class:`Detection` boxes centred on the
    predicted stems, labelled ``crop``/``weed``, scored by the heatmap peak."""

    name = "stems"

    def __init__(self, model: StemNet, meta: dict[str, Any] | None = None, camera: PinholeCamera | None = None,
                 threshold: float = 0.3, nms_cells: int = 5, leaf_reach: float = LEAF_REACH, threads: int = 1,
                 crop_radius_m: float = CROP_RADIUS) -> None:
        self.model = model.eval()
        self.meta = dict(meta or {})
        self.camera = camera
        self.threshold = float(threshold)
        self.nms_cells = int(nms_cells)
        self.leaf_reach = float(leaf_reach)
        self.threads = int(threads)
        self.crop_radius_m = float(crop_radius_m)

    @classmethod
    def load(cls, path: str | Path | None = None, camera: PinholeCamera | None = None, **kw: Any) -> StemNetDetector:
        """Load weights (default: the committed :data:`WEIGHTS`)."""
        p = Path(path) if path else WEIGHTS
        if not p.is_file():
            raise InvalidInputError("weights", f"no stems weights at {p} (train them: bonnbot-opt train-stems)")
        blob = torch.load(p, map_location="cpu", weights_only=True)
        model = StemNet(int(blob["meta"].get("width", TRAINING.width)))
        model.load_state_dict(blob["state"])
        return cls(model, blob["meta"], camera, **kw)

    def heatmaps(self, rgb: np.ndarray) -> np.ndarray:
        """The net's output for one frame, ``(6, H/4, W/4)`` (heatmaps after the sigmoid). Runs torch on
        ``threads`` threads (default 1: a net this small gains nothing from more, and on a shared CPU spinning
        threads cost 10×); the caller's setting is restored."""
        before = torch.get_num_threads()
        if self.threads and self.threads != before:
            torch.set_num_threads(self.threads)
        try:
            with torch.inference_mode():
                out = self.model(torch.from_numpy(_input(rgb))[None])[0].numpy()
        finally:
            if torch.get_num_threads() != before:
                torch.set_num_threads(before)
        out[:2] = 1.0 / (1.0 + np.exp(-out[:2]))
        return out

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        check_image(rgb, self.camera.width if self.camera else None, self.camera.height if self.camera else None)
        cam = self.camera or PinholeCamera.d455(rgb.shape[1], rgb.shape[0])
        return decode(self.heatmaps(rgb), self.threshold, rgb.shape[1], rgb.shape[0], self.nms_cells, self.leaf_reach,
                      self.crop_radius_m / cam.gsd)


def decode(out: np.ndarray, threshold: float, width: int, height: int, nms_cells: int = 3,
           leaf_reach: float = 0.0, crop_radius_px: float = 0.0) -> list[Detection]:
    """Detections from a net output ``(6, h, w)`` (heatmaps already through the sigmoid; module docstring): peaks
    that are the maximum of their ``nms_cells``×``nms_cells`` neighbourhood (odd; 3 cells = ±8.8 mm); with
    ``leaf_reach`` > 0, less the peaks :func:`leaf_peaks` calls a stronger plant's leaves; with ``crop_radius_px``
    > 0, less the crop peaks within that distance (px) of a stronger crop peak (one plant, :data:`CROP_RADIUS`)."""
    heat = out[:2]
    best = heat.max(axis=0)
    cls = heat.argmax(axis=0)
    k = max(1, int(nms_cells)) | 1
    peak = (best >= threshold) & (best == cv2.dilate(best, np.ones((k, k), np.uint8)))
    ys, xs = np.nonzero(peak)
    u = (xs + 0.5 + out[2, ys, xs]) * _STRIDE - 0.5
    v = (ys + 0.5 + out[3, ys, xs]) * _STRIDE - 0.5
    size = np.exp(np.clip(out[4:6, ys, xs], 0.0, 7.0)).T.reshape(-1, 2)
    label = cls[ys, xs]
    score = best[ys, xs]
    keep = np.ones(len(u), bool)
    if leaf_reach > 0:
        keep = ~leaf_peaks(np.column_stack((u, v)), size, label, score, leaf_reach)
    if crop_radius_px > 0:
        kept: list[int] = []
        for i in np.argsort(-score, kind="stable"):
            if keep[i] and label[i] == 0:
                if any(math.hypot(u[i] - u[j], v[i] - v[j]) < crop_radius_px for j in kept):
                    keep[i] = False
                else:
                    kept.append(int(i))
    dets = []
    for i in np.nonzero(keep)[0]:
        su, sv = float(u[i]), float(v[i])
        bw, bh = float(size[i, 0]), float(size[i, 1])
        box = (max(su - bw / 2, 0.0), max(sv - bh / 2, 0.0), min(su + bw / 2, float(width)),
               min(sv + bh / 2, float(height)))
        if box[2] - box[0] < 1 or box[3] - box[1] < 1:
            continue
        # keep the box centred on the stem where the image edge cuts it (the tracker uses the centre)
        hw, hh = min(su - box[0], box[2] - su), min(sv - box[1], box[3] - sv)
        if hw > 0.5 and hh > 0.5:
            box = (su - hw, sv - hh, su + hw, sv + hh)
        dets.append(Detection(box, CLASSES[int(label[i])], float(score[i]), bw * bh))
    return dets


def leaf_peaks(stems: np.ndarray, sizes: np.ndarray, labels: np.ndarray, scores: np.ndarray,
               reach: float = 1.0, classes: Sequence[int] = (1,), ratio: float = LEAF_RATIO) -> np.ndarray:
    """Which heatmap peaks are a stronger plant's leaves (a boolean per peak; DESIGN §12).

    A big weed's blade tips can peak too (a grass tuft's stem is where its blades meet, at one end of the plant).
    Such a peak lies on the plant, and the plant's own stem peak is stronger and predicts the plant's visible
    size ``(w, h)`` (px): wherever in its box the stem is, every point of the plant lies within ``w``, ``h`` of
    the stem on each axis. And a blade tip looks less like a stem than the stem does: the net scores it lower
    (median 0.38 against 0.69 for true stems, held-out rows). So a peak of a class in ``classes`` (default: weeds)
    whose stem ``stems[i]`` (px) lies within ``reach``·``(w, h)`` of a peak of the same class that scores more than
    ``1/ratio`` times as high is that plant's leaf. Greedy in ``scores`` order: a leaf suppresses nothing. Two weeds
    stay two where neither's size reaches the other's stem (two small weeds 3 cm apart) or both score alike; a
    weaker weed that close to a bigger one is taken for its leaf (the measured price, §12). Crops are not
    suppressed by default: corn plants' leaves reach their neighbours' stems."""
    stems = np.asarray(stems, float).reshape(-1, 2)
    sizes = np.asarray(sizes, float).reshape(-1, 2)
    leaf = np.zeros(len(stems), bool)
    kept: list[int] = []
    for i in np.argsort(-np.asarray(scores, float), kind="stable"):
        if labels[i] in classes:
            for j in kept:
                if (labels[j] == labels[i] and scores[i] < ratio * scores[j]
                        and abs(stems[i, 0] - stems[j, 0]) < reach * sizes[j, 0]
                        and abs(stems[i, 1] - stems[j, 1]) < reach * sizes[j, 1]):
                    leaf[i] = True
                    break
        if not leaf[i]:
            kept.append(int(i))
    return leaf


# ----------------------------------------------------------------------------------------------- training


def stem_targets(objects: Sequence[Any], width: int, height: int, min_area_px: int = 30
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets of one frame at the output resolution: heatmaps ``(2, h, w)``; stem offset and log visible size
    ``(4, h, w)``; the stem mask ``(h, w)`` (cells holding a stem)."""
    h, w = height // _STRIDE, width // _STRIDE
    heat = np.zeros((2, h, w), np.float32)
    reg = np.zeros((4, h, w), np.float32)
    mask = np.zeros((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    for o in objects:
        if o.area < min_area_px:
            continue
        u, v = o.stem
        if not (0 <= u < width and 0 <= v < height):
            continue
        cx, cy = (u + 0.5) / _STRIDE - 0.5, (v + 0.5) / _STRIDE - 0.5
        ix, iy = int(round(cx)), int(round(cy))
        if not (0 <= ix < w and 0 <= iy < h):
            continue
        c = 0 if o.cls == "crop" else 1
        g = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 2.0)
        heat[c] = np.maximum(heat[c], g)
        heat[c, iy, ix] = 1.0
        x0, y0, x1, y1 = o.box
        # the visible extent's size (the truth detector's box, centred on the stem; DESIGN §12): a box twice the
        # stem's reach instead doubled the DR tracker's gate and swapped neighbouring corn plants' tracks
        bw = max(float(x1 - x0), 2.0)
        bh = max(float(y1 - y0), 2.0)
        reg[:, iy, ix] = (cx - ix, cy - iy, math.log(bw), math.log(bh))
        mask[iy, ix] = 1.0
    return heat, reg, mask


def training_frames(recipe: StemTraining, progress: Callable[[str], None] | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Render the recipe's rows: inputs ``(n, 3, 180, 320)``, heatmaps, regression targets and stem masks."""
    from bonnbot_opt.perception.synth import RowConfig, generate_row

    xs, hs, rs, ms = [], [], [], []
    for i in range(recipe.rows):
        crop = "sugar_beet" if i % 2 == 0 else "corn"
        row = generate_row(RowConfig(length_m=recipe.length_m, crop=crop, seed=recipe.seed_base + i,
                                     weed_density=(6.0, 10.0, 15.0, 20.0)[i % 4]))
        for k in range(0, len(row), recipe.frame_stride):
            f = row.render(k)
            heat, reg, mask = stem_targets(row.objects(f), row.camera.width, row.camera.height)
            xs.append(_input(f.rgb))
            hs.append(heat)
            rs.append(reg)
            ms.append(mask)
        if progress is not None:
            progress(f"row {i + 1}/{recipe.rows}: {len(xs)} frames")
    return np.stack(xs), np.stack(hs), np.stack(rs), np.stack(ms)


def _focal(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (α = 2, β = 4), normalised by the number of stems."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0
    pos_loss = -((1 - p) ** 2 * torch.log(p))[pos].sum()
    neg_loss = -((1 - target) ** 4 * p ** 2 * torch.log(1 - p))[~pos].sum()
    return (pos_loss + neg_loss) / max(int(pos.sum()), 1)


def train_stems(out: str | Path, recipe: StemTraining = TRAINING, *,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train a :class:`StemNet` by ``recipe`` and save it to ``out`` (atomically); returns the summary (final loss,
    the recipe, wall time)."""
    t0 = time.perf_counter()
    frames = training_frames(recipe, progress)
    return fit_stems(out, frames, recipe, progress=progress, t0=t0)


def fit_stems(out: str | Path, frames: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
              recipe: StemTraining = TRAINING, *, progress: Callable[[str], None] | None = None,
              t0: float | None = None) -> dict[str, Any]:
    """The optimisation half of :func:`train_stems` on frames :func:`training_frames` rendered for ``recipe``."""
    t0 = time.perf_counter() if t0 is None else t0
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _fit(out, frames, recipe, progress, t0)
    finally:
        torch.set_num_threads(threads)


def _fit(out: str | Path, frames: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], recipe: StemTraining,
         progress: Callable[[str], None] | None, t0: float) -> dict[str, Any]:
    torch.manual_seed(recipe.seed)
    rng = np.random.default_rng(recipe.seed)
    X, Hm, Rg, Mk = frames
    n, _, H, W = X.shape
    c = recipe.crop
    model = StemNet(recipe.width)
    opt = torch.optim.Adam(model.parameters(), lr=recipe.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, recipe.iterations)
    model.train()
    losses = []
    for it in range(recipe.iterations):
        idx = rng.integers(0, n, recipe.batch)
        ys = rng.integers(0, (H - c) // 2 + 1, recipe.batch) * 2
        xs = rng.integers(0, (W - c) // 2 + 1, recipe.batch) * 2
        xb = np.stack([X[i, :, y:y + c, x:x + c] for i, y, x in zip(idx, ys, xs, strict=True)])
        sl = [(i, y // 2, x // 2) for i, y, x in zip(idx, ys, xs, strict=True)]
        hb = np.stack([Hm[i, :, y:y + c // 2, x:x + c // 2] for i, y, x in sl])
        rb = np.stack([Rg[i, :, y:y + c // 2, x:x + c // 2] for i, y, x in sl])
        mb = np.stack([Mk[i, y:y + c // 2, x:x + c // 2] for i, y, x in sl])
        if rng.random() < 0.5:  # horizontal flip: the offset's u flips with it
            xb, hb, rb, mb = xb[..., ::-1], hb[..., ::-1], rb[..., ::-1].copy(), mb[..., ::-1]
            rb[:, 0] = -rb[:, 0]
        xt, ht = torch.from_numpy(np.ascontiguousarray(xb)), torch.from_numpy(np.ascontiguousarray(hb))
        rt, mt = torch.from_numpy(np.ascontiguousarray(rb)), torch.from_numpy(np.ascontiguousarray(mb))
        pred = model(xt)
        l_heat = _focal(pred[:, :2], ht)
        m = mt[:, None] > 0
        n_pos = max(int(m.sum()), 1)
        l_off = (torch.abs(pred[:, 2:4] - rt[:, :2]) * m).sum() / n_pos
        l_size = (torch.abs(pred[:, 4:6] - rt[:, 2:4]) * m).sum() / n_pos
        loss = l_heat + l_off + recipe.size_weight * l_size
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if progress is not None and (it + 1) % 50 == 0:
            progress(f"iteration {it + 1}/{recipe.iterations}: loss {np.mean(losses[-50:]):.3f}")
    model.eval()
    meta = {"width": recipe.width, "recipe": asdict(recipe), "frames": int(n),
            "final_loss": float(np.mean(losses[-50:])), "wall_s": round(time.perf_counter() - t0, 1),
            "loss_history": [round(v, 4) for v in losses[:: max(1, len(losses) // 100)]]}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    torch.save({"state": model.state_dict(), "meta": meta}, tmp)
    tmp.replace(out)
    return meta


# --------------------------------------------------------------------------------------------- evaluation


@dataclass
class StemScore(DetectionScore):
    """Per class: true positives, false positives, false negatives (:class:`DetectionScore`, with its precision and
    recall) and the stem errors (m, on the ground) of the true positives."""

    err_m: list[float] | None = None

    def __iadd__(self, other: DetectionScore) -> StemScore:
        super().__iadd__(other)
        if isinstance(other, StemScore) and other.err_m:
            self.err_m = (self.err_m or []) + other.err_m
        return self

    @property
    def stem_error_cm(self) -> float:
        e = self.err_m or []
        return 100.0 * float(np.mean(e)) if e else float("nan")


def score_stems(dets: Sequence[Detection], objects: Sequence[Any], gsd_m: float, cls: str, *,
                gate_m: float = 0.04, min_area_px: int = 30, width: int = 640, height: int = 360,
                into: StemScore | None = None) -> StemScore:
    """Match one frame's detections of class ``cls`` (their box centres: where a sprayer would aim) to the visible
    plants of that class (≥ ``min_area_px``, stem inside the image) by linear assignment of their stem distance
    within ``gate_m`` (m on the ground, ``gsd_m`` m per pixel)."""
    from scipy.optimize import linear_sum_assignment

    sc = into or StemScore(err_m=[])
    if sc.err_m is None:
        sc.err_m = []
    gt = np.array([o.stem for o in objects if o.cls == cls and o.area >= min_area_px
                   and 0 <= o.stem[0] < width and 0 <= o.stem[1] < height], float).reshape(-1, 2)
    pc = np.array([d.centre for d in dets if d.label == cls], float).reshape(-1, 2)
    if len(gt) and len(pc):
        dist = np.hypot(pc[:, None, 0] - gt[None, :, 0], pc[:, None, 1] - gt[None, :, 1]) * gsd_m
        cost = np.where(dist <= gate_m, dist, 1e6)
        r, c = linear_sum_assignment(cost)
        ok = cost[r, c] < 1e6
        tp = int(ok.sum())
        sc.err_m.extend(float(v) for v in dist[r[ok], c[ok]])
    else:
        tp = 0
    sc.tp += tp
    sc.fp += len(pc) - tp
    sc.fn += len(gt) - tp
    return sc
