"""Synthetic crop rows seen by the nadir camera: RGB + depth frames at 15 Hz with ground truth.

A row is a strip of textured soil (world frame, ENU metres, rows along ``+x``) with crops on straight
lines (corn: 0.75 m row spacing, sugar beet: 0.5 m) and weeds of several species (uniform plus
patches). Plants are made of leaves (polygons in metres, tapered and bent); wind swings every leaf about
its stem (long corn leaves most) and gusts vary; the robot drives along the row (weave, speed changes,
roll/pitch wobble); lighting changes (cloud gain, a moving shadow band, colour cast) and sensor noise
are added. Ground truth per frame: an instance map (plant index + 1, occlusion respected), the
category, box and stem pixel of every visible plant; per row: the world position of every plant.

Rendering per frame: the soil mosaic (2 mm/px, made once) is warped with the ground→image
homography (``cv2.warpPerspective``), then the visible plants' leaves are projected and filled with
``cv2.fillPoly``. A 640×360 frame takes a few milliseconds.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.localization.sensors import (
    GnssConfig,
    GnssLog,
    OdometryConfig,
    OdometryLog,
    Trajectory,
    simulate_gnss,
    simulate_odometry,
    simulate_trajectory,
)
from bonnbot_opt.perception.camera import PinholeCamera

log = logging.getLogger(__name__)

#: COCO categories of the synthetic data (supercategory crop / weed).
CATEGORIES: list[dict] = [
    {"id": 1, "name": "corn", "supercategory": "crop"},
    {"id": 2, "name": "sugar_beet", "supercategory": "crop"},
    {"id": 3, "name": "weed_grass", "supercategory": "weed"},
    {"id": 4, "name": "weed_dicot", "supercategory": "weed"},
    {"id": 5, "name": "weed_chenopodium", "supercategory": "weed"},
    {"id": 6, "name": "weed_thistle", "supercategory": "weed"},
]
CROP_CATEGORY_IDS = frozenset({1, 2})
_CAT_BY_NAME = {c["name"]: c["id"] for c in CATEGORIES}
CLASSES = ("crop", "weed")


def category_class(category_id: int) -> str:
    """``"crop"`` or ``"weed"`` for a category id."""
    return "crop" if int(category_id) in CROP_CATEGORY_IDS else "weed"


# ------------------------------------------------------------------------------------------ plant models


@dataclass(frozen=True)
class _Species:
    leaves: tuple[int, int]
    length: tuple[float, float]  # m
    width_ratio: tuple[float, float]
    curvature: tuple[float, float]
    height: tuple[float, float]  # m
    rgb: tuple[int, int, int]
    layout: str  # "ranks" (two opposite ranks), "rosette", "tuft"
    wind: float  # leaf swing amplitude (rad) at wind = 1 for a 0.15 m leaf


_SPECIES: dict[str, _Species] = {
    "corn": _Species((4, 7), (0.06, 0.19), (0.10, 0.16), (-0.25, 0.25), (0.15, 0.30), (72, 150, 48), "ranks", 0.30),
    "sugar_beet": _Species((4, 8), (0.03, 0.08), (0.55, 0.75), (-0.1, 0.1), (0.06, 0.15), (52, 122, 42),
                           "rosette", 0.10),
    "weed_grass": _Species((2, 5), (0.03, 0.09), (0.06, 0.10), (-0.4, 0.4), (0.03, 0.10), (96, 160, 62), "tuft",
                           0.30),
    "weed_dicot": _Species((4, 8), (0.008, 0.022), (0.45, 0.6), (-0.1, 0.1), (0.01, 0.03), (64, 140, 52),
                           "rosette", 0.06),
    "weed_chenopodium": _Species((2, 6), (0.014, 0.035), (0.6, 0.8), (-0.1, 0.1), (0.02, 0.05), (112, 158, 92),
                                 "rosette", 0.08),
    "weed_thistle": _Species((4, 8), (0.02, 0.05), (0.25, 0.35), (-0.15, 0.15), (0.02, 0.05), (58, 118, 60),
                             "rosette", 0.06),
}

_LEAF_SAMPLES = 9


def _leaf_outline(length: float, width: float, curvature: float) -> np.ndarray:
    """Closed leaf polygon (2·samples, 2) in leaf coordinates (m): base at the origin, tip at ``+u``."""
    s = np.linspace(0.0, 1.0, _LEAF_SAMPLES)
    w = width * np.maximum(np.sin(np.pi * s) ** 0.6, 0.35 * (1.0 - s))
    u = s * length
    vc = curvature * length * s * s
    left = np.column_stack([u, vc + w / 2])
    right = np.column_stack([u, vc - w / 2])[::-1]
    return np.vstack([left, right])


@dataclass
class Plant:
    """One plant: ``index`` (unique in the row), COCO ``category_id``, stem at ``x, y`` (m, world),
    ``height_m``; leaf outlines ``(n_leaves, 2·samples, 2)`` in leaf coordinates, their base angles
    (rad, world), swing amplitude/frequency/phase, the colour (RGB) per leaf and the stem disc radius."""

    index: int
    category_id: int
    x: float
    y: float
    height_m: float
    outlines: np.ndarray
    angles: np.ndarray
    swing: np.ndarray
    freq: np.ndarray
    phase: np.ndarray
    colours: np.ndarray
    disc_r: float
    radius: float

    @property
    def cls(self) -> str:
        return category_class(self.category_id)

    def polygons(self, t: float, wind: float, gust: float) -> tuple[np.ndarray, np.ndarray]:
        """World leaf polygons at time ``t`` (s) and the stem's world position (wind sways it a little)."""
        a = wind * gust
        ph = 2 * np.pi * self.freq * t + self.phase
        ang = self.angles + a * self.swing * np.sin(ph)
        shrink = 1.0 - 0.25 * a * np.abs(self.swing) * np.abs(np.sin(ph + 1.3))  # leaves lifted by the wind
        sway = 0.004 * a * self.height_m / 0.2
        sx = self.x + sway * math.sin(2 * math.pi * 0.7 * t + self.phase[0])
        sy = self.y + sway * math.cos(2 * math.pi * 0.9 * t + self.phase[0])
        c, s = np.cos(ang), np.sin(ang)
        u = self.outlines[..., 0] * shrink[:, None]
        v = self.outlines[..., 1]
        px = sx + c[:, None] * u - s[:, None] * v
        py = sy + s[:, None] * u + c[:, None] * v
        return np.stack([px, py], axis=-1), np.array([sx, sy])


def make_plant(index: int, species: str, x: float, y: float, rng: np.random.Generator, growth: float = 1.0) -> Plant:
    """Draw a plant of ``species`` (a category name) with its stem at ``(x, y)`` (m)."""
    sp = _SPECIES[species]
    n = int(rng.integers(sp.leaves[0], sp.leaves[1] + 1))
    size = growth * rng.uniform(0.8, 1.2)
    if sp.layout == "ranks":  # corn: leaves alternate in two opposite ranks, older (outer) leaves longer
        base = rng.uniform(0, np.pi)
        angles = base + np.pi * (np.arange(n) % 2) + rng.normal(0, 0.3, n)
        lengths = np.sort(rng.uniform(*sp.length, n))[::-1] * size
    elif sp.layout == "tuft":
        base = rng.uniform(0, 2 * np.pi)
        angles = base + rng.uniform(-1.0, 1.0, n)
        lengths = rng.uniform(*sp.length, n) * size
    else:
        angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n + rng.normal(0, 0.25, n)
        lengths = rng.uniform(*sp.length, n) * size
    widths = lengths * rng.uniform(*sp.width_ratio, n)
    curv = rng.uniform(*sp.curvature, n)
    outlines = np.stack([_leaf_outline(L, W, c) for L, W, c in zip(lengths, widths, curv, strict=True)])
    swing = sp.wind * np.sqrt(lengths / 0.15) * rng.uniform(0.6, 1.4, n) * rng.choice([-1.0, 1.0], n)
    rgb = np.asarray(sp.rgb, float)
    tint = rng.normal(0, 8, 3)
    colours = np.clip(rgb + tint + rng.normal(0, 6, (n, 3)) * rng.uniform(0.9, 1.1, (n, 1)), 0, 255)
    return Plant(index=index, category_id=_CAT_BY_NAME[species], x=float(x), y=float(y),
                 height_m=float(rng.uniform(*sp.height) * growth), outlines=outlines, angles=angles,
                 swing=swing, freq=rng.uniform(0.6, 2.0, n), phase=rng.uniform(0, 2 * np.pi, n),
                 colours=colours, disc_r=float(0.45 * widths.max()), radius=float(lengths.max() * 1.05))


# ---------------------------------------------------------------------------------------------- the row


@dataclass(frozen=True)
class RowConfig:
    """What a synthetic row looks like (lengths in m, speed in m/s, densities per m²).

    ``wind``, ``lighting`` range 0 (none) .. 1 (strong); ``wobble_deg`` is the roll/pitch std."""

    length_m: float = 10.0
    crop: str = "corn"
    row_spacing_m: float | None = None
    crop_spacing_m: float | None = None
    emergence: float = 0.92
    weed_density: float = 10.0
    weed_mix: tuple[tuple[str, float], ...] = (("weed_grass", 0.3), ("weed_dicot", 0.3),
                                               ("weed_chenopodium", 0.25), ("weed_thistle", 0.15))
    weed_patchiness: float = 0.5
    growth: float = 1.0
    speed: float = 0.5
    wind: float = 0.5
    wobble_deg: float = 0.3
    lighting: float = 0.5
    weave_m: float = 0.02
    width: int = 640
    height: int = 360
    fps: float = 15.0
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    seed: int = 0

    def validated(self) -> RowConfig:
        if self.crop not in ("corn", "sugar_beet"):
            raise InvalidInputError("crop", f"expected 'corn' or 'sugar_beet', got {self.crop!r}")
        if not self.length_m > 0 or self.length_m > 500:
            raise InvalidInputError("length_m", f"must be in (0, 500] m, got {self.length_m}")
        if not self.speed > 0:
            raise InvalidInputError("speed", "must be positive")
        if self.weed_density < 0:
            raise InvalidInputError("weed_density", "must be >= 0")
        if self.width < 64 or self.height < 36:
            raise InvalidInputError("image size", f"at least 64x36 pixels, got {self.width}x{self.height}")
        for name in ("wind", "lighting"):
            v = getattr(self, name)
            if not 0 <= v <= 2:
                raise InvalidInputError(name, f"must be in [0, 2], got {v}")
        for sp, _w in self.weed_mix:
            if sp not in _SPECIES or sp in ("corn", "sugar_beet"):
                raise InvalidInputError("weed_mix", f"unknown weed species {sp!r}")
        return self

    @classmethod
    def calm(cls, **kw: object) -> RowConfig:
        """No wind, no wobble, constant light, perfect odometry, clean GNSS (a reference row)."""
        base: dict[str, object] = dict(wind=0.0, wobble_deg=0.0, lighting=0.0, weave_m=0.0,
                                       odometry=OdometryConfig.perfect(), gnss=GnssConfig.clean())
        base.update(kw)
        return cls(**base)  # type: ignore[arg-type]


@dataclass
class Frame:
    """One rendered frame: ``index``, time ``t`` (s), ``rgb`` (H, W, 3 uint8, RGB order), ``depth``
    (H, W uint16 mm, or None), ``instances`` (H, W uint16: plant index + 1, 0 = soil), the true robot
    pose ``(x, y, yaw)`` and wobble ``(roll, pitch)`` (rad)."""

    index: int
    t: float
    rgb: np.ndarray
    depth: np.ndarray | None
    instances: np.ndarray
    pose: tuple[float, float, float]
    wobble: tuple[float, float]


@dataclass
class FrameObject:
    """Ground truth of one plant in one frame: box ``(x0, y0, x1, y1)`` (pixels, exclusive end),
    visible ``area`` (pixels), the stem pixel ``(u, v)`` and the plant's ``index``/``category_id``."""

    index: int
    category_id: int
    box: tuple[int, int, int, int]
    area: int
    stem: tuple[float, float]

    @property
    def cls(self) -> str:
        return category_class(self.category_id)


class SyntheticRow:
    """A generated row: plants, true trajectory, sensor logs and a frame renderer (see module doc).

    Attributes: ``config``, ``camera``, ``plants`` (list of :class:`Plant`), ``trajectory`` (truth),
    ``frame_times`` (s), ``odometry`` (odometry at the frame times), ``gnss`` (10 Hz fixes),
    ``crop_rows_y`` (world lateral position of each crop line, m)."""

    MOSAIC_RES = 0.002  # m per soil-mosaic pixel

    def __init__(self, config: RowConfig, camera: PinholeCamera | None = None) -> None:
        cfg = config.validated()
        self.config = cfg
        self.camera = camera or PinholeCamera.d455(cfg.width, cfg.height, rate_hz=cfg.fps)
        if (self.camera.width, self.camera.height) != (cfg.width, cfg.height):
            self.camera = replace(self.camera, width=cfg.width, height=cfg.height)
        rng = np.random.default_rng(cfg.seed)
        self._rng_plants, self._rng_traj, self._rng_sens, self._rng_img = rng.spawn(4)
        cam = self.camera
        self.trajectory: Trajectory = simulate_trajectory(cfg.length_m, cfg.speed, weave_m=cfg.weave_m,
                                                          wobble_deg=cfg.wobble_deg, rng=self._rng_traj)
        self.frame_times = np.arange(0.0, float(self.trajectory.t[-1]), 1.0 / cfg.fps)
        self.odometry: OdometryLog = simulate_odometry(self.trajectory, self.frame_times, cfg.odometry, self._rng_sens)
        self.gnss: GnssLog = simulate_gnss(self.trajectory, cfg.gnss, self._rng_sens)
        # field extent: everything the camera can see along the drive
        view_w, view_h = cam.view_m
        self.x_min = cam.mount_x - view_h / 2 - 0.35
        self.x_max = float(self.trajectory.x.max()) + cam.mount_x + view_h / 2 + 0.35
        self.y_half = view_w / 2 + 0.25
        self.plants: list[Plant] = []
        self.crop_rows_y = self._crop_lines()
        self._place_plants()
        self._plant_x = np.array([p.x for p in self.plants])
        self._max_radius = max((p.radius for p in self.plants), default=0.0) + 0.02
        self._mosaic, self._mosaic_A = self._make_soil()
        self._light = self._lighting_process()
        self._gust = self._gust_process()
        self._noise = [self._rng_img.normal(0, 2.5, (cfg.height, cfg.width, 3)).astype(np.float32) for _ in range(3)]

    # -- layout
    def _crop_lines(self) -> np.ndarray:
        spacing = self.config.row_spacing_m or (0.75 if self.config.crop == "corn" else 0.5)
        offset = spacing / 2 if self.config.crop == "corn" else 0.0
        lines = [offset + k * spacing for k in range(-4, 5)]
        return np.array([y for y in lines if abs(y) < self.y_half - 0.1])

    def _place_plants(self) -> None:
        cfg, rng = self.config, self._rng_plants
        spacing = cfg.crop_spacing_m or (0.16 if cfg.crop == "corn" else 0.20)
        idx = 0
        for y0 in self.crop_rows_y:
            xs = np.arange(self.x_min + rng.uniform(0, spacing), self.x_max, spacing)
            xs = xs + rng.normal(0, 0.12 * spacing, len(xs))
            for x in xs[rng.random(len(xs)) < cfg.emergence]:
                self.plants.append(make_plant(idx, cfg.crop, x, y0 + rng.normal(0, 0.01), rng, cfg.growth))
                idx += 1
        area = (self.x_max - self.x_min) * 2 * self.y_half
        n = int(rng.poisson(cfg.weed_density * area))
        names = [s for s, _ in cfg.weed_mix]
        w = np.array([v for _, v in cfg.weed_mix], float)
        w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1 / len(w))
        n_patch = int(round(n * cfg.weed_patchiness))
        xs = rng.uniform(self.x_min, self.x_max, n - n_patch)
        ys = rng.uniform(-self.y_half, self.y_half, n - n_patch)
        if n_patch:
            centres = max(1, n_patch // 12)
            cx = rng.uniform(self.x_min, self.x_max, centres)
            cy = rng.uniform(-self.y_half, self.y_half, centres)
            k = rng.integers(0, centres, n_patch)
            xs = np.concatenate([xs, cx[k] + rng.normal(0, 0.2, n_patch)])
            ys = np.concatenate([ys, np.clip(cy[k] + rng.normal(0, 0.15, n_patch), -self.y_half, self.y_half)])
        taken: list[tuple[float, float]] = [(p.x, p.y) for p in self.plants]
        pts = np.array(taken) if taken else np.zeros((0, 2))
        for x, y in zip(xs, ys, strict=True):
            if len(pts) and np.min(np.hypot(pts[:, 0] - x, pts[:, 1] - y)) < 0.03:
                continue  # no two stems closer than 3 cm
            sp = names[int(rng.choice(len(names), p=w))]
            self.plants.append(make_plant(idx, sp, x, y, rng, cfg.growth))
            pts = np.vstack([pts, [x, y]])
            idx += 1
        # draw order: short plants first so that tall ones occlude them
        self.plants.sort(key=lambda p: p.x)
        for i, p in enumerate(self.plants):
            p.index = i
        self._draw_rank = np.argsort(np.argsort([p.height_m for p in self.plants], kind="stable"))

    def _make_soil(self) -> tuple[np.ndarray, np.ndarray]:
        """Soil texture mosaic (RGB uint8) and the matrix from mosaic pixels to world (X, Y, 1)."""
        rng, res = self._rng_img, self.MOSAIC_RES
        x0, x1 = self.x_min - 0.6, self.x_max + 0.6
        y0, y1 = -self.y_half - 0.6, self.y_half + 0.6
        w, h = int((x1 - x0) / res) + 1, int((y1 - y0) / res) + 1
        base = np.array([118, 92, 68], np.float32) * rng.uniform(0.85, 1.1)
        img = np.empty((h, w, 3), np.float32)
        img[:] = base
        field_ = np.zeros((h, w), np.float32)
        for cell, amp in ((160, 18.0), (40, 12.0), (8, 8.0), (2, 10.0)):
            small = rng.normal(0, 1, (max(h // cell, 2), max(w // cell, 2))).astype(np.float32)
            field_ += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC if cell > 2 else cv2.INTER_NEAREST)
        img += field_[..., None] * np.array([1.0, 0.85, 0.7], np.float32)
        moist = cv2.resize(rng.normal(0, 1, (max(h // 300, 2), max(w // 300, 2))).astype(np.float32), (w, h))
        img *= (1.0 - 0.08 * moist)[..., None]
        n_stones = int((x1 - x0) * (y1 - y0) * 60)
        for _ in range(n_stones):
            c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            ax = (int(rng.integers(1, 5)), int(rng.integers(1, 4)))
            g = float(rng.uniform(120, 175))
            cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, (g, g * 0.95, g * 0.9), -1)
        n_straw = int((x1 - x0) * (y1 - y0) * 4)
        for _ in range(n_straw):
            p = np.array([rng.integers(0, w), rng.integers(0, h)])
            a = rng.uniform(0, np.pi)
            q = p + (rng.uniform(10, 40) * np.array([np.cos(a), np.sin(a)])).astype(int)
            cv2.line(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), (170, 150, 95), 1)
        mosaic = np.clip(img, 0, 255).astype(np.uint8)
        # mosaic column j -> X = x0 + j·res; row i -> Y = y1 − i·res
        A = np.array([[res, 0.0, x0], [0.0, -res, y1], [0.0, 0.0, 1.0]])
        return mosaic, A

    def _lighting_process(self) -> np.ndarray:
        """Per-frame (gain, shadow centre u, shadow width, r, g, b cast)."""
        n = len(self.frame_times)
        rng, L = self._rng_img, self.config.lighting
        dt = 1.0 / self.config.fps

        def ou(sigma: float, tau: float) -> np.ndarray:
            a = math.exp(-dt / tau)
            out = np.empty(n)
            out[0] = rng.normal(0, sigma) if n else 0
            for i in range(1, n):
                out[i] = a * out[i - 1] + sigma * math.sqrt(1 - a * a) * rng.normal()
            return out

        gain = 1.0 + L * np.clip(ou(0.18, 4.0), -0.45, 0.4)
        shadow_u = self.config.width * (0.5 + ou(0.5, 8.0))
        shadow_w = self.config.width * (0.15 + 0.1 * np.abs(ou(1.0, 6.0)))
        cast = 1.0 + L * np.column_stack([ou(0.03, 6.0), ou(0.015, 6.0), ou(0.03, 6.0)])
        return np.column_stack([gain, shadow_u, shadow_w, cast])

    def _gust_process(self) -> np.ndarray:
        n = len(self.frame_times)
        g = np.ones(n)
        dt = 1.0 / self.config.fps
        a = math.exp(-dt / 1.5)
        v = 0.0
        for i in range(n):
            v = a * v + 0.5 * math.sqrt(1 - a * a) * self._rng_img.normal()
            g[i] = max(0.2, 1.0 + v)
        return g

    # -- rendering
    def __len__(self) -> int:
        return len(self.frame_times)

    def true_pose(self, k: int) -> tuple[tuple[float, float, float], tuple[float, float]]:
        """True pose ``(x, y, yaw)`` and wobble ``(roll, pitch)`` at frame ``k``."""
        t = self.frame_times[k]
        x, y, yaw = self.trajectory.at(t)
        r, p = self.trajectory.wobble_at(t)
        return (float(x), float(y), float(yaw)), (float(r), float(p))

    def visible_plants(self, pose: tuple[float, float, float], wobble: tuple[float, float] = (0.0, 0.0)
                       ) -> list[int]:
        """Indices (into ``plants``) of plants that may be in view at ``pose``."""
        fp = self.camera.footprint(pose, *wobble)
        r = self._max_radius
        lo = np.searchsorted(self._plant_x, fp[:, 0].min() - r)
        hi = np.searchsorted(self._plant_x, fp[:, 0].max() + r)
        ymin, ymax = fp[:, 1].min(), fp[:, 1].max()
        return [i for i in range(lo, hi)
                if ymin - self.plants[i].radius <= self.plants[i].y <= ymax + self.plants[i].radius]

    def render(self, k: int, *, depth: bool = False) -> Frame:
        """Render frame ``k`` (RGB, instance map and, with ``depth``, a depth image in mm)."""
        pose, wobble = self.true_pose(k)
        return self.render_at(pose, wobble, float(self.frame_times[k]), k, depth=depth)

    def render_at(self, pose: tuple[float, float, float], wobble: tuple[float, float], t: float, k: int, *,
                  depth: bool = False) -> Frame:
        """Render the view from robot ``pose`` (m, m, rad; the row's world frame) with ``wobble`` (roll, pitch,
        rad) at time ``t`` (s; the plants' wind); ``k`` picks the frame's light, gust and noise (modulo the row's
        frame count). :meth:`render` is this at the row's own trajectory; a player that drives its own
        trajectory over the row (:mod:`bonnbot_opt.ros.scenario`) calls it directly."""
        cfg, cam = self.config, self.camera
        k = int(k) % max(len(self.frame_times), 1)
        H = cam.homography(pose, *wobble)
        W, Hh = cam.width, cam.height
        img = cv2.warpPerspective(self._mosaic, H @ self._mosaic_A, (W, Hh), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT)
        inst = np.zeros((Hh, W), np.uint16)
        hmap = np.zeros((Hh, W), np.float32) if depth else None
        vis = self.visible_plants(pose, wobble)
        vis.sort(key=lambda i: self._draw_rank[i])
        gust = float(self._gust[k])
        shift = 3
        scale = float(1 << shift)
        for i in vis:
            p = self.plants[i]
            polys, stem = p.polygons(t, cfg.wind, gust)
            n_l, n_p, _ = polys.shape
            pts = np.concatenate([polys.reshape(-1, 2), stem[None, :]])
            uv = cam.world_to_image(pts, pose, *wobble)
            leaf_uv = np.round(uv[:-1] * scale).astype(np.int32).reshape(n_l, n_p, 2)
            su, sv = uv[-1]
            disc = max(1, int(round(p.disc_r / (cam.height_m - p.height_m * 0.5) * cam.fx)))
            for j in range(n_l):
                col = tuple(float(c) for c in p.colours[j])
                cv2.fillPoly(img, [leaf_uv[j]], col, lineType=cv2.LINE_AA, shift=shift)
            cv2.circle(img, (int(round(su * scale)), int(round(sv * scale))), disc * int(scale),
                       tuple(float(c) * 0.9 for c in p.colours[0]), -1, cv2.LINE_AA, shift)
            cv2.fillPoly(inst, list(leaf_uv), i + 1, lineType=cv2.LINE_8, shift=shift)
            cv2.circle(inst, (int(round(su * scale)), int(round(sv * scale))), disc * int(scale), i + 1, -1,
                       cv2.LINE_8, shift)
            if hmap is not None:
                cv2.fillPoly(hmap, list(leaf_uv), float(p.height_m * 0.8), lineType=cv2.LINE_8, shift=shift)
        rgb = self._light_and_noise(img, k)
        dimg = None
        if depth:
            d = cam.ground_depth(pose, *wobble) - hmap
            d += self._noise[k % 3][..., 0] * 0.0008 * d
            dimg = np.clip(d * 1000.0, 0, 65535).astype(np.uint16)
        return Frame(index=k, t=t, rgb=rgb, depth=dimg, instances=inst, pose=pose, wobble=wobble)

    def _light_and_noise(self, img: np.ndarray, k: int) -> np.ndarray:
        if self.config.lighting <= 0:
            return img
        gain, su, sw, cr, cg, cb = self._light[k]
        u = np.arange(self.config.width, dtype=np.float32)
        shadow = 1.0 - 0.4 * self.config.lighting * np.exp(-0.5 * ((u - su) / (0.5 * sw)) ** 8)
        g = (gain * shadow)[None, :, None] * np.array([cr, cg, cb], np.float32)[None, None, :]
        out = img.astype(np.float32) * g + self._noise[k % 3]
        return np.clip(out, 0, 255).astype(np.uint8)

    def frames(self, *, depth: bool = False, stride: int = 1) -> Iterator[Frame]:
        """Render every ``stride``-th frame in order."""
        for k in range(0, len(self), stride):
            yield self.render(k, depth=depth)

    # -- ground truth
    def objects(self, frame: Frame) -> list[FrameObject]:
        """Ground-truth objects visible in ``frame`` (box from the instance map, stem projected)."""
        inst = frame.instances
        ys, xs = np.nonzero(inst)
        if len(ys) == 0:
            return []
        lab = inst[ys, xs]
        order = np.argsort(lab, kind="stable")
        lab, ys, xs = lab[order], ys[order], xs[order]
        starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
        x0 = np.minimum.reduceat(xs, starts)
        x1 = np.maximum.reduceat(xs, starts)
        y0 = np.minimum.reduceat(ys, starts)
        y1 = np.maximum.reduceat(ys, starts)
        counts = np.diff(np.r_[starts, len(lab)])
        ids = lab[starts].astype(int) - 1
        stems = self.camera.world_to_image(np.array([[self.plants[i].x, self.plants[i].y] for i in ids]),
                                           frame.pose, *frame.wobble)
        return [FrameObject(index=int(i), category_id=self.plants[i].category_id,
                            box=(int(a), int(b), int(c) + 1, int(d) + 1), area=int(n),
                            stem=(float(s[0]), float(s[1])))
                for i, a, b, c, d, n, s in zip(ids, x0, y0, x1, y1, counts, stems, strict=True)]

    def plant_world(self) -> np.ndarray:
        """``(n, 2)`` world stem positions (m) of all plants, in ``plants`` order."""
        return np.array([[p.x, p.y] for p in self.plants])


@dataclass
class GroundTruthCounter:
    """Accumulates which plants the camera saw: a plant counts when its stem projected inside the image
    in some frame and it was visible with at least ``min_area_px`` pixels in at least ``min_frames``
    frames (a plant glimpsed once, e.g. under a leaf, is not countable by any tracker)."""

    width: int
    height: int
    min_area_px: int = 30
    min_frames: int = 3
    max_area: dict[int, int] = field(default_factory=dict)
    frames_seen: dict[int, int] = field(default_factory=dict)
    stem_seen: set[int] = field(default_factory=set)
    category: dict[int, int] = field(default_factory=dict)

    def add(self, objects: list[FrameObject]) -> None:
        for o in objects:
            self.max_area[o.index] = max(self.max_area.get(o.index, 0), o.area)
            if o.area >= self.min_area_px:
                self.frames_seen[o.index] = self.frames_seen.get(o.index, 0) + 1
            self.category[o.index] = o.category_id
            if 0 <= o.stem[0] < self.width and 0 <= o.stem[1] < self.height:
                self.stem_seen.add(o.index)

    def counted(self) -> list[int]:
        return sorted(i for i in self.stem_seen if self.frames_seen.get(i, 0) >= self.min_frames)

    def counts(self) -> dict[str, int]:
        out = dict.fromkeys(CLASSES, 0)
        for i in self.counted():
            out[category_class(self.category[i])] += 1
        return out


def generate_row(config: RowConfig | None = None, camera: PinholeCamera | None = None, **kw: object
                 ) -> SyntheticRow:
    """Build a :class:`SyntheticRow` (``kw`` override fields of ``config``)."""
    cfg = replace(config or RowConfig(), **kw) if kw else (config or RowConfig())  # type: ignore[arg-type]
    return SyntheticRow(cfg, camera)
