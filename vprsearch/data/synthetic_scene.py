"""The renderer of the synthetic forest places (:mod:`vprsearch.data.synthetic`).

A *place* is a layout drawn from ``numpy.random.default_rng((seed, place))``: horizon and
hills, a distant tree line, trunks (position, depth, width, lean, bark brightness,
broadleaf or conifer), canopy blobs, rocks, undergrowth and sometimes a path. An *image*
of a place is that layout rendered with opencv under a condition and a view, drawn from
``default_rng((seed, place, condition, view))``:

- season: ``summer`` (full green canopy), ``autumn`` (warm leaf colours, thinner canopy,
  leaf litter), ``winter`` (snow on the ground, rocks and branches, bare broadleaf trees,
  grey sky), ``spring`` (pale, partly open canopy, fresh ground);
- illumination: gamma, gain, contrast, colour tint and cast shadows;
- fog (blend towards a fog colour) and Gaussian sensor noise;
- viewpoint: a small perspective warp (shift, rotation, scale, corner jitter).

The season breaks raw pixels (a snowy ground inverts the ground/trunk contrast, the
canopy disappears) while the trunk pattern, rocks, hills and conifers keep the place's
structure, so a learned descriptor can beat a raw-pixel one.

Images are drawn at ``SUPERSAMPLE`` times the requested size and reduced with
``cv2.INTER_AREA`` (anti-aliasing).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

__all__ = ["GENERATOR_VERSION", "SUPERSAMPLE", "KNOWN_CONDITIONS", "place_layout", "render_image"]

# Bump when the rendering changes: it is part of every cache key and fingerprint.
GENERATOR_VERSION = 1
SUPERSAMPLE = 2
# Fixed numbering of conditions (independent of the order a user lists them in), so an
# image's random stream does not change when the condition list does.
KNOWN_CONDITIONS = ("summer", "autumn", "winter", "spring")


# --------------------------------------------------------------------------- layout
@functools.lru_cache(maxsize=4096)  # one layout serves every condition and view of a place; read-only
def place_layout(seed: int, place: int) -> dict:
    """The structure of one place, in image-relative units (x, y in [0, 1], y down)."""
    rng = np.random.default_rng((seed, place, 0x51ACE))
    horizon = rng.uniform(0.32, 0.58)
    # Hills: a smooth random skyline above the horizon (stays in every season).
    hill_x = np.linspace(0.0, 1.0, 9)
    hill_y = horizon - rng.uniform(0.0, 0.16, size=9) * rng.uniform(0.3, 1.0)
    # Distant tree line: a band of small spiky silhouettes, a place-specific pattern.
    n_far = int(rng.integers(6, 16))
    far = [(rng.uniform(0, 1), rng.uniform(0.03, 0.14), rng.uniform(0.02, 0.05)) for _ in range(n_far)]
    trees = []
    for _ in range(int(rng.integers(3, 9))):
        depth = rng.uniform(0.25, 1.0)  # 1 = near the camera: wide, tall, low base
        trees.append(
            {
                "x": rng.uniform(-0.05, 1.05),
                "depth": depth,
                "width": rng.uniform(0.025, 0.07) * (0.4 + depth),
                "lean": rng.uniform(-0.06, 0.06),
                "bark": rng.uniform(0.12, 0.95) if rng.random() < 0.25 else rng.uniform(0.1, 0.4),  # some birches
                "conifer": bool(rng.random() < 0.35),
                "crown": rng.uniform(0.12, 0.3) * (0.5 + depth),
                "crown_h": rng.uniform(0.05, 0.35),  # how high the crown starts above the base
                "branches": [
                    (rng.uniform(0.35, 0.9), rng.choice([-1, 1]) * rng.uniform(0.4, 1.2), rng.uniform(0.08, 0.2))
                    for _ in range(int(rng.integers(2, 5)))
                ],
                "blobs": [
                    (rng.normal(0, 0.5), rng.normal(0, 0.35), rng.uniform(0.35, 0.7))
                    for _ in range(int(rng.integers(4, 8)))
                ],
            }
        )
    trees.sort(key=lambda t: t["depth"])  # far trees first (painter's order)
    rocks = [
        (rng.uniform(0, 1), rng.uniform(0.1, 0.95), rng.uniform(0.03, 0.1), rng.uniform(0.35, 0.75))
        for _ in range(int(rng.integers(0, 5)))
    ]
    bushes = [
        (rng.uniform(0, 1), rng.uniform(0.2, 1.0), rng.uniform(0.03, 0.09)) for _ in range(int(rng.integers(1, 7)))
    ]
    path = None
    if rng.random() < 0.4:
        path = (
            rng.uniform(0.2, 0.8),
            rng.uniform(0.15, 0.5),
            rng.uniform(0.01, 0.05),
        )  # bottom x, bottom width, top width
    return {
        "horizon": horizon,
        "hills": np.stack([hill_x, hill_y], 1),
        "far": far,
        "trees": trees,
        "rocks": rocks,
        "bushes": bushes,
        "path": path,
        "ground_tone": rng.uniform(-0.15, 0.15),
        "sky_tone": rng.uniform(-0.1, 0.1),
    }


# --------------------------------------------------------------------------- palettes
# Colours (RGB 0..255) and canopy settings of each season. ``ground`` is shifted by the
# place's ``ground_tone`` times ``ground_tone_gain`` (snow hides it); ``leaf`` is the box a
# canopy blob's colour is drawn from uniformly (autumn: one of three hues, see _leaf_colour;
# winter: bare trees); ``keep`` is the fraction of canopy blobs that keep their leaves.
_SEASONS: dict[str, dict] = {
    "summer": {
        "sky_top": (90, 140, 215),
        "sky_bottom": (175, 205, 235),
        "ground": (70, 120, 45),
        "ground_tone_gain": (60, 40, 0),
        "far": (45, 85, 50),
        "leaf": ((30, 70), (90, 140), (25, 60)),
        "keep": 1.0,
        "crown_scale": 1.0,
        "snow": False,
        "bush": (40, 105, 35),
        "rock": (120, 120, 115),
        "path": (150, 125, 90),
        "conifer": (25, 70, 40),
    },
    "autumn": {
        "sky_top": (120, 145, 190),
        "sky_bottom": (200, 200, 210),
        "ground": (140, 95, 45),
        "ground_tone_gain": (40, 30, 0),
        "far": (110, 80, 45),
        "leaf": "hues",
        "keep": 0.6,
        "crown_scale": 0.8,
        "snow": False,
        "bush": (150, 90, 30),
        "rock": (115, 110, 100),
        "path": (130, 100, 70),
        "conifer": (30, 65, 40),
    },
    "winter": {
        "sky_top": (175, 180, 190),
        "sky_bottom": (215, 218, 225),
        "ground": (232, 236, 242),
        "ground_tone_gain": (0, 0, 0),
        "far": (95, 95, 100),
        "leaf": None,
        "keep": 0.0,
        "crown_scale": 0.0,
        "snow": True,
        "bush": (220, 225, 232),
        "rock": (100, 100, 105),
        "path": (200, 200, 205),
        "conifer": (35, 55, 45),
    },
    "spring": {
        "sky_top": (130, 170, 225),
        "sky_bottom": (205, 225, 240),
        "ground": (110, 150, 70),
        "ground_tone_gain": (50, 30, 0),
        "far": (80, 120, 70),
        "leaf": ((100, 150), (160, 210), (50, 90)),
        "keep": 0.75,
        "crown_scale": 0.75,
        "snow": False,
        "bush": (95, 160, 60),
        "rock": (125, 125, 120),
        "path": (160, 140, 105),
        "conifer": (30, 80, 45),
    },
}
_AUTUMN_HUES = ((200, 80, 20), (225, 160, 30), (160, 40, 25))  # orange, yellow, red


def _leaf_colour(leaf: Any, rng: np.random.Generator) -> Callable[[], Any] | None:
    """A function drawing one canopy blob's colour from ``rng`` (None: no leaves)."""
    if leaf is None:
        return None
    if leaf == "hues":  # autumn: one of three hues, each channel jittered by +-25
        return lambda: _AUTUMN_HUES[rng.choice(3)] + rng.uniform(-25, 25, 3)
    return lambda: tuple(rng.uniform(lo, hi) for lo, hi in leaf)


def _season_palette(condition: str, rng: np.random.Generator, layout: dict) -> dict:
    """Colours (RGB 0..255) and canopy settings of one season at one place."""
    if condition not in _SEASONS:
        raise ValueError(f"unknown synthetic condition {condition!r}; allowed: {list(KNOWN_CONDITIONS)}")
    season = _SEASONS[condition]
    g = layout["ground_tone"]
    ground = tuple(c + k * g for c, k in zip(season["ground"], season["ground_tone_gain"]))
    return {**season, "ground": ground, "leaf": _leaf_colour(season["leaf"], rng)}


def _c(colour) -> tuple[int, int, int]:
    """A colour for cv2 drawing (ints, clipped to 0..255); plain Python: called ~60 times an image."""
    return tuple(min(255, max(0, int(v))) for v in colour)


# --------------------------------------------------------------------------- rendering
def _draw_scene(layout: dict, pal: dict, rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Draw the season's scene, RGB float32 [h, w, 3] in 0..255."""
    aa = cv2.LINE_AA
    hy = int(layout["horizon"] * h)
    img = np.empty((h, w, 3), np.float32)
    t = np.linspace(0, 1, max(hy, 1))[:, None]
    sky = (1 - t) * np.array(pal["sky_top"]) + t * np.array(pal["sky_bottom"]) + 40 * layout["sky_tone"]
    img[:hy] = sky[:, None, :]
    img[hy:] = pal["ground"]
    # Ground texture: darker patches (moss, litter, snow drifts), a few per image.
    for _ in range(int(rng.integers(4, 10))):
        cx, cy = rng.uniform(0, w), rng.uniform(hy, h)
        axes = (int(rng.uniform(0.05, 0.2) * w), int(rng.uniform(0.01, 0.05) * h) + 1)
        shade = np.array(pal["ground"]) * rng.uniform(0.8, 1.08)
        cv2.ellipse(img, (int(cx), int(cy)), axes, 0, 0, 360, _c(shade), -1, aa)
    # Hills and far tree line: silhouettes above the horizon.
    hills = (layout["hills"] * [w, h]).astype(np.int32)
    poly = np.concatenate([hills, [[w, hy + 1], [0, hy + 1]]]).astype(np.int32)
    hill_col = np.array(pal["far"]) * 1.15 if not pal["snow"] else np.array((200, 203, 210))
    cv2.fillPoly(img, [poly], _c(hill_col), aa)
    for fx, fh, fw in layout["far"]:
        base_y = np.interp(fx, layout["hills"][:, 0], layout["hills"][:, 1])
        tri = np.array([[fx - fw, base_y + 0.01], [fx + fw, base_y + 0.01], [fx, base_y - fh]]) * [w, h]
        cv2.fillPoly(img, [tri.astype(np.int32)], _c(pal["far"]), aa)
    # Path: a trapezoid narrowing towards the horizon.
    if layout["path"] is not None:
        bx, bw, tw = layout["path"]
        quad = np.array(
            [[bx - bw / 2, 1.0], [bx + bw / 2, 1.0], [0.5 + tw, layout["horizon"]], [0.5 - tw, layout["horizon"]]]
        )
        cv2.fillPoly(img, [(quad * [w, h]).astype(np.int32)], _c(pal["path"]), aa)
    # Rocks and bushes on the ground, far ones (higher) first.
    ground_y = lambda v: layout["horizon"] + (1 - layout["horizon"]) * v
    for rx, ry, rr, tone in sorted(layout["rocks"], key=lambda r: r[1]):
        c = (int(rx * w), int(ground_y(ry) * h))
        ax = (max(1, int(rr * w)), max(1, int(rr * 0.6 * h)))
        cv2.ellipse(img, c, ax, 0, 180, 360, _c(np.array(pal["rock"]) * (0.5 + tone)), -1, aa)
        if pal["snow"]:  # snow cap on the upper half
            cv2.ellipse(img, c, (ax[0], max(1, ax[1] // 2)), 0, 180, 360, _c((235, 238, 244)), -1, aa)
    for bx, by, br in sorted(layout["bushes"], key=lambda b: b[1]):
        c = (int(bx * w), int(ground_y(by) * h))
        col = np.array(pal["bush"]) * rng.uniform(0.85, 1.1)
        cv2.ellipse(img, c, (max(1, int(br * w)), max(1, int(br * 0.7 * h))), 0, 180, 360, _c(col), -1, aa)
    # Trees in depth order.
    for tree in layout["trees"]:
        _draw_tree(img, tree, layout, pal, rng, h, w)
    return img


def _draw_tree(img: np.ndarray, tree: dict, layout: dict, pal: dict, rng: np.random.Generator, h: int, w: int) -> None:
    aa = cv2.LINE_AA
    base_y = layout["horizon"] + (1 - layout["horizon"]) * (tree["depth"] ** 1.5) * 0.95
    top_y = -0.1 if tree["depth"] > 0.55 else base_y - 0.5 - tree["depth"]
    x0, x1 = tree["x"], tree["x"] + tree["lean"]
    half = tree["width"] / 2
    bark = 255 * tree["bark"]
    bark_col = (bark * 0.95, bark * 0.88, bark * 0.8)
    trunk = np.array([[x0 - half, base_y], [x0 + half, base_y], [x1 + half * 0.6, top_y], [x1 - half * 0.6, top_y]])
    cv2.fillPoly(img, [(trunk * [w, h]).astype(np.int32)], _c(bark_col), aa)
    if tree["bark"] > 0.6:  # birch marks: dark bands
        for v in np.linspace(0.1, 0.9, 5):
            y = base_y + (top_y - base_y) * v
            xm = x0 + (x1 - x0) * v
            p0, p1 = (int((xm - half * 0.8) * w), int(y * h)), (int((xm + half * 0.2) * w), int(y * h))
            cv2.line(img, p0, p1, _c((40, 40, 40)), max(1, h // 90), aa)
    crown_y = base_y - tree["crown_h"] - 0.25 * tree["depth"]
    if tree["conifer"]:  # evergreen: a stack of triangles in every season
        size = tree["crown"]
        for k in range(3):
            cy = crown_y - k * size * 0.45
            sw = size * (0.55 - 0.12 * k)
            tri = np.array([[x1 - sw, cy + size * 0.35], [x1 + sw, cy + size * 0.35], [x1, cy - size * 0.35]])
            cv2.fillPoly(
                img, [(tri * [w, h]).astype(np.int32)], _c(np.array(pal["conifer"]) * rng.uniform(0.9, 1.1)), aa
            )
            if pal["snow"]:
                cap = np.array([[x1 - sw * 0.5, cy], [x1 + sw * 0.5, cy], [x1, cy - size * 0.35]])
                cv2.fillPoly(img, [(cap * [w, h]).astype(np.int32)], _c((235, 238, 244)), aa)
        return
    # Broadleaf: branches (always drawn; visible when the canopy is thin or gone).
    thick = max(1, int(tree["width"] * w * 0.25))
    for v, direction, length in tree["branches"]:
        sx = x0 + (x1 - x0) * v
        sy = base_y + (crown_y - base_y) * v
        ex, ey = sx + direction * length * 0.5, sy - length * 0.6
        cv2.line(img, (int(sx * w), int(sy * h)), (int(ex * w), int(ey * h)), _c(bark_col), thick, aa)
        if pal["snow"]:  # snow lies on the upper side of the branch
            off = max(1, thick // 2 + 1)
            cv2.line(
                img,
                (int(sx * w), int(sy * h) - off),
                (int(ex * w), int(ey * h) - off),
                _c((240, 242, 247)),
                max(1, thick // 2 + 1),
                aa,
            )
    if pal["leaf"] is None:
        return
    r_crown = tree["crown"] * pal["crown_scale"]
    for bx, by, br in tree["blobs"]:
        if rng.random() > pal["keep"]:
            continue  # thinner canopy: this blob has lost its leaves
        cx, cy = x1 + bx * tree["crown"], crown_y + by * tree["crown"]
        ax = (max(1, int(br * r_crown * w)), max(1, int(br * r_crown * 0.8 * h)))
        cv2.ellipse(img, (int(cx * w), int(cy * h)), ax, 0, 0, 360, _c(pal["leaf"]()), -1, aa)


def _view_warp(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A small random perspective (3x3): shift +-8 % (x) / 4 % (y), rotation +-4 deg, scale 0.93-1.12, corners +-3 %."""
    ang = math.radians(rng.uniform(-4, 4))
    s = rng.uniform(0.93, 1.12)
    tx, ty = rng.uniform(-0.08, 0.08) * w, rng.uniform(-0.04, 0.04) * h
    a = cv2.getRotationMatrix2D((w / 2, h / 2), math.degrees(ang), s)
    a[:, 2] += (tx, ty)
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = cv2.transform(src[None], a)[0] + rng.uniform(-0.03, 0.03, (4, 2)).astype(np.float32) * [w, h]
    return cv2.getPerspectiveTransform(src, dst.astype(np.float32))


def render_image(seed: int, place: int, condition: str, view: int, size: tuple[int, int]) -> np.ndarray:
    """One image of ``place`` under ``condition`` and ``view``: uint8 RGB [H, W, 3].

    Layout from (seed, place); season colours, lighting, fog, noise and viewpoint from
    (seed, place, condition, view), so the same arguments give the same pixels.
    """
    if condition not in KNOWN_CONDITIONS:
        raise ValueError(f"unknown synthetic condition {condition!r}; allowed: {list(KNOWN_CONDITIONS)}")
    H, W = int(size[0]), int(size[1])
    h, w = H * SUPERSAMPLE, W * SUPERSAMPLE
    layout = place_layout(seed, place)
    rng = np.random.default_rng((seed, place, KNOWN_CONDITIONS.index(condition) + 1, view, 0xC0D))
    img = _draw_scene(layout, _season_palette(condition, rng, layout), rng, h, w)  # [h, w, 3]
    # Cast shadows: a few dark soft bands across the ground and trunks (sunny conditions).
    if rng.random() < 0.6:
        mask = np.zeros((h, w), np.float32)
        for _ in range(int(rng.integers(1, 4))):
            x = rng.uniform(0, w)
            pts = np.array(
                [
                    [x, h * layout["horizon"]],
                    [x + rng.uniform(0.05, 0.2) * w, h * layout["horizon"]],
                    [x + rng.uniform(0.1, 0.5) * w, h],
                    [x + rng.uniform(-0.2, 0.1) * w, h],
                ],
                np.int32,
            )
            cv2.fillPoly(mask, [pts], 1.0)
        mask = cv2.GaussianBlur(mask, (0, 0), 0.02 * w + 0.5)
        img *= (1 - rng.uniform(0.2, 0.45) * mask)[..., None]
    img = cv2.warpPerspective(img, _view_warp(rng, h, w), (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)  # [H, W, 3]
    # Illumination: gamma, gain, contrast and tint; fog towards a grey-blue; noise.
    x = np.clip(img / 255.0, 0, 1)
    x = x ** rng.uniform(0.7, 1.4)
    x = (x - x.mean()) * rng.uniform(0.75, 1.2) + x.mean() * rng.uniform(0.7, 1.25)
    x = x * (1 + rng.uniform(-0.08, 0.08, 3))
    fog = rng.uniform(0, 0.35) if rng.random() < 0.5 else 0.0
    x = (1 - fog) * x + fog * np.array([0.78, 0.8, 0.84])
    x = x * 255 + rng.normal(0, rng.uniform(2, 7), x.shape)
    return np.clip(x, 0, 255).astype(np.uint8)
