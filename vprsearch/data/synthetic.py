"""Procedurally generated forest places: the embedded default data set (no download).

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
``cv2.INTER_AREA`` (anti-aliasing). ``render_bank`` renders a set of (place, condition,
view) triples and caches it as an ``.npz`` (atomic write) under ``cache_dir``, the env
``VPRSEARCH_CACHE`` or ``~/.cache/vprsearch``, keyed by every setting and
``GENERATOR_VERSION``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
from pathlib import Path

import cv2
import numpy as np

from ..fileio import atomic_path

# Bump when the rendering changes: it is part of every cache key and fingerprint.
GENERATOR_VERSION = 1
SUPERSAMPLE = 2
# Fixed numbering of conditions (independent of the order a user lists them in), so an
# image's random stream does not change when the condition list does.
KNOWN_CONDITIONS = ("summer", "autumn", "winter", "spring")


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """Cache folder: the argument, else env ``VPRSEARCH_CACHE``, else ``~/.cache/vprsearch``."""
    if cache_dir is not None:
        return Path(cache_dir)
    env = os.environ.get("VPRSEARCH_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "vprsearch"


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
def _season_palette(condition: str, rng: np.random.Generator, layout: dict) -> dict:
    """Colours (RGB 0..255) and canopy settings of one season."""
    g = layout["ground_tone"]
    if condition == "summer":
        leaf = lambda: (rng.uniform(30, 70), rng.uniform(90, 140), rng.uniform(25, 60))
        return {
            "sky_top": (90, 140, 215),
            "sky_bottom": (175, 205, 235),
            "ground": (70 + 60 * g, 120 + 40 * g, 45),
            "far": (45, 85, 50),
            "leaf": leaf,
            "keep": 1.0,
            "crown_scale": 1.0,
            "snow": False,
            "bush": (40, 105, 35),
            "rock": (120, 120, 115),
            "path": (150, 125, 90),
            "conifer": (25, 70, 40),
        }
    if condition == "autumn":

        def leaf():
            hue = rng.choice(3)
            return [(200, 80, 20), (225, 160, 30), (160, 40, 25)][hue] + rng.uniform(-25, 25, 3)

        return {
            "sky_top": (120, 145, 190),
            "sky_bottom": (200, 200, 210),
            "ground": (140 + 40 * g, 95 + 30 * g, 45),
            "far": (110, 80, 45),
            "leaf": leaf,
            "keep": 0.6,
            "crown_scale": 0.8,
            "snow": False,
            "bush": (150, 90, 30),
            "rock": (115, 110, 100),
            "path": (130, 100, 70),
            "conifer": (30, 65, 40),
        }
    if condition == "winter":
        return {
            "sky_top": (175, 180, 190),
            "sky_bottom": (215, 218, 225),
            "ground": (232, 236, 242),
            "far": (95, 95, 100),
            "leaf": None,
            "keep": 0.0,
            "crown_scale": 0.0,
            "snow": True,
            "bush": (220, 225, 232),
            "rock": (100, 100, 105),
            "path": (200, 200, 205),
            "conifer": (35, 55, 45),
        }
    if condition == "spring":
        leaf = lambda: (rng.uniform(100, 150), rng.uniform(160, 210), rng.uniform(50, 90))
        return {
            "sky_top": (130, 170, 225),
            "sky_bottom": (205, 225, 240),
            "ground": (110 + 50 * g, 150 + 30 * g, 70),
            "far": (80, 120, 70),
            "leaf": leaf,
            "keep": 0.75,
            "crown_scale": 0.75,
            "snow": False,
            "bush": (95, 160, 60),
            "rock": (125, 125, 120),
            "path": (160, 140, 105),
            "conifer": (30, 80, 45),
        }
    raise ValueError(f"unknown synthetic condition {condition!r}; allowed: {list(KNOWN_CONDITIONS)}")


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


# --------------------------------------------------------------------------- banks
def bank_key(seed: int, triples: list[tuple[int, str, int]], size: tuple[int, int]) -> str:
    """Hash of everything that decides a bank's pixels."""
    payload = json.dumps(
        {
            "v": GENERATOR_VERSION,
            "ss": SUPERSAMPLE,
            "seed": int(seed),
            "size": [int(size[0]), int(size[1])],
            "triples": [list(t) for t in triples],
        }
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def render_bank(
    seed: int,
    triples: list[tuple[int, str, int]],
    size: tuple[int, int],
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
) -> np.ndarray:
    """Render (place, condition, view) triples: uint8 [N, H, W, 3] RGB, in the given order.

    With ``use_cache`` the bank is read from / written to ``<cache_root>/synthetic-<key>.npz``
    (written to a temporary file in the same folder and renamed, so readers never see a
    partial file).
    """
    path = cache_root(cache_dir) / f"synthetic-{bank_key(seed, triples, size)}.npz"
    if use_cache and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return z["images"]
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache file is re-rendered and replaced
    images = (
        np.stack([render_image(seed, p, c, v, size) for p, c, v in triples])
        if triples
        else np.zeros((0, int(size[0]), int(size[1]), 3), np.uint8)
    )
    if use_cache:
        with atomic_path(path, fsync=False) as tmp, open(tmp, "wb") as f:
            np.savez(f, images=images)
    return images


# --------------------------------------------------------------------------- data set
# Defaults: 100 training places, the same 400 training images as before (a trial's cost is
# dominated by training on them, so it is unchanged), and 200 validation and 200 test places,
# so each evaluation split has 200 database images and 600 queries (3 query conditions).
# The earlier default, 200 places cut 50/25/25, gave 150 validation queries: a Recall@1
# resolution of 0.0067 and a standard error near 0.04, too coarse for BCR's R_F - R_B.
# Cost, measured with 1 thread (ForestsNet width 16, 64x64, 20 epochs, depth 18 / 50):
# encoding the validation split was 0.9 % / 1.5 % of training with 200 images and is
# 3.2 % / 3.2 % with 800, i.e. about 2 % extra per trial; the paired bootstrap of BCR adds
# 0.03 s. Rendering the 2000-image bank takes about 12 s once, then it is cached. The
# bank's cache key hashes every (place, condition, view), so it changed with the defaults.
SYNTHETIC_DEFAULTS = {
    "places": 500,
    "conditions": list(KNOWN_CONDITIONS),
    "database": "summer",
    "queries": None,
    "views": 1,
    "split": (0.2, 0.4, 0.4),
}


def build_synthetic(
    size: tuple[int, int],
    seed: int = 0,
    places: int = 500,
    conditions: list[str] | None = None,
    database: str = "summer",
    queries: list[str] | None = None,
    views: int = 1,
    split=(0.2, 0.4, 0.4),
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
):
    """The synthetic train / val / test splits (``formats.ReaderOutput``).

    Defaults (``SYNTHETIC_DEFAULTS``): 500 places cut 20/40/40, i.e. 100 training places
    (400 images) and 200 places for each of val and test (200 database images and 600
    queries each).

    Places ``0 .. places-1`` are cut into contiguous blocks by ``split`` (layouts are
    independent draws, so contiguous blocks are random place sets). Train: every place of
    the train block under every condition (database and queries), ``views`` views each,
    labelled by place. Val / test: database = view 0 of ``database``; queries = view 0 of
    each query condition (default: every other condition), listed condition by condition.
    A database and a query image of one place still differ in viewpoint, because the view
    is drawn from (seed, place, condition, view).
    """
    from .formats import EvalArrays, ReaderOutput, TrainArrays, split_bounds

    conditions = list(KNOWN_CONDITIONS) if conditions is None else list(conditions)
    for c in conditions:
        if c not in KNOWN_CONDITIONS:
            raise ValueError(f"synthetic: unknown condition {c!r}; allowed: {list(KNOWN_CONDITIONS)}")
    if database not in conditions:
        raise ValueError(f"synthetic: database condition {database!r} is not among conditions {conditions}")
    queries = [c for c in conditions if c != database] if queries is None else list(queries)
    bad = [c for c in queries if c not in conditions or c == database]
    if bad or not queries:
        raise ValueError(
            f"synthetic: query conditions {queries} must be a non-empty subset of {conditions} "
            f"without the database condition {database!r}"
        )
    if int(places) < 3 or int(views) < 1:
        raise ValueError(f"synthetic: places must be >= 3 and views >= 1, got places={places}, views={views}")
    bounds = split_bounds(int(places), split)
    blocks = [list(range(bounds[s], bounds[s + 1])) for s in range(3)]
    if min(len(b) for b in blocks) == 0:
        raise ValueError(f"synthetic: split {tuple(split)} of {places} places leaves an empty section")
    used = [database, *queries]
    train_t = [(p, c, v) for p in blocks[0] for c in used for v in range(int(views))]
    eval_t = [(p, c, 0) for s in (1, 2) for c in used for p in blocks[s]]
    bank = render_bank(seed, train_t + eval_t, size, cache_dir=cache_dir, use_cache=use_cache)
    train = TrainArrays(
        bank[: len(train_t)], np.array([p - bounds[0] for p, _, _ in train_t], np.int64), len(blocks[0])
    )
    offset = len(train_t)

    def eval_set(s: int) -> EvalArrays:
        nonlocal offset
        n = len(blocks[s])
        db = bank[offset : offset + n]
        qs = bank[offset + n : offset + n * len(used)]
        offset += n * len(used)
        name = lambda p, c: f"place{p:05d}/{c}"
        return EvalArrays(
            db,
            qs,
            [np.array([i], np.int64) for _ in queries for i in range(n)],
            [name(p, database) for p in blocks[s]],
            [name(p, c) for c in queries for p in blocks[s]],
            [c for c in queries for _ in blocks[s]],
        )

    val, test = eval_set(1), eval_set(2)
    info = {
        "format": "synthetic",
        "generator_version": GENERATOR_VERSION,
        "places": int(places),
        "conditions": used,
        "database_condition": database,
        "query_conditions": queries,
        "views": int(views),
        "cache_key": bank_key(seed, train_t + eval_t, size),
    }
    return ReaderOutput(train, val, test, [], info)
