"""Re-renders a `digsight sim prototype` frame folder with OpenCV's own tag drawing, so that
accuracy figures can be checked on images no digsight code made.

Every image of the folder is drawn anew from its `truth.jsonl` (each tag's true image corners,
per camera and frame) and nothing else of digsight's: the tag bitmaps come from
`cv2.aruco.generateImageMarker` (DICT_APRILTAG_36h11), each tag's plane is mapped by the
homography of its four true corners (exact for the prototype's distortion-free cameras) onto a
4×4 supersampled canvas, averaged to pixels with `cv2.resize(INTER_AREA)`, blurred with `cv2.GaussianBlur` (σ 0.6 px, on
the pixels), given Gaussian noise σ 2 grey levels and rounded: issue 15's clean camera, made
another way. Each tag has two cells of white plate around its black border (drawn first for
every tag, so a board's neighbouring plates never cover a border) on a 0.35 grey background;
black 0.05, white 0.85, linear sensor.

Sampling: by default each sub-pixel is read at a random point of its own square (stratified
jitter), so that a pixel's value is an unbiased estimate of its area coverage. `--sampling grid`
reads it at the sub-pixel's centre with `cv2.warpPerspective` (INTER_NEAREST), as a plain
supersampler does: every straight edge is then drawn where the nearest quarter-pixel step puts it,
up to 1/8 px from its truth, and an axis-aligned edge (the prototype's upright tags facing level
cameras have two) keeps that error along its whole length — a renderer's error the image cannot
show, kept as an option to measure what it does.

    python3 bench/opencv/opencv_render.py SOURCE_FOLDER OUT_FOLDER [--seed N]
    python3 bench/opencv/compare.py --folder OUT_FOLDER --accuracy-only --noise-threshold 0
"""

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

SUPERSAMPLING = 4
CELL_PX = 32  # bitmap pixels per tag cell
TAG_CELLS = 8  # tag36h11: 6×6 data cells inside a one-cell black border
PLATE_CELLS = 2  # white beyond the black border
BLACK, WHITE, BACKGROUND = 0.05, 0.85, 0.35
BLUR_SIGMA_PX = 0.6
NOISE = 2.0

DICTIONARY = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)


def canvas_point(uv) -> list[float]:
    """A pixel coordinate ((0, 0) the top-left pixel's centre) on the supersampled canvas."""
    return [SUPERSAMPLING * (c + 0.5) - 0.5 for c in uv]


def tag_bitmap(tag_id: int, orientation: int) -> np.ndarray:
    """OpenCV's drawing of the tag (black border included), turned by one of the square's eight
    symmetries so that its corners come out in AprilTag's order (see `orientation`)."""
    image = cv2.aruco.generateImageMarker(DICTIONARY, tag_id, TAG_CELLS * CELL_PX, borderBits=1)
    if orientation >= 4:
        image = np.fliplr(image)
    return np.ascontiguousarray(np.rot90(image, orientation % 4))


def square_corners(side_px: float, offset_px: float) -> np.ndarray:
    """AprilTag's corner order of a square in bitmap coordinates: bottom-left, bottom-right,
    top-right, top-left of the upright tag, on the pixels' outer edges."""
    a, b = offset_px - 0.5, offset_px + side_px - 0.5
    return np.float32([[a, b], [b, b], [b, a], [a, a]])


def warp(source: np.ndarray, corners_src: np.ndarray, corners_uv, size, border: float) -> np.ndarray:
    h = cv2.getPerspectiveTransform(corners_src, np.float32([canvas_point(p) for p in corners_uv]))
    return cv2.warpPerspective(source, h, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=border)


def render_grid(tags: list[dict], width: int, height: int, orientation: int) -> np.ndarray:
    """The supersampled canvas, each sub-pixel sampled at its centre by `cv2.warpPerspective`."""
    size = (width * SUPERSAMPLING, height * SUPERSAMPLING)
    canvas = np.full((size[1], size[0]), BACKGROUND, np.float32)
    side = TAG_CELLS * CELL_PX
    # The plates: the black square's corners mapped from a plate bitmap PLATE_CELLS wider.
    plate = np.ones((side + 2 * PLATE_CELLS * CELL_PX,) * 2, np.float32)
    for t in tags:
        mask = warp(plate, square_corners(side, PLATE_CELLS * CELL_PX), t["corners"], size, 0.0)
        canvas[mask > 0.5] = WHITE
    for t in tags:
        bitmap = tag_bitmap(t["id"], orientation).astype(np.float32) / 255.0
        square = square_corners(side, 0.0)
        inside = warp(np.ones_like(bitmap), square, t["corners"], size, 0.0) > 0.5
        value = warp(BLACK + (WHITE - BLACK) * bitmap, square, t["corners"], size, BACKGROUND)
        canvas[inside] = value[inside]
    return canvas


def render_jittered(tags: list[dict], width: int, height: int, orientation: int, rng) -> np.ndarray:
    """The supersampled canvas, each sub-pixel sampled at a random point of its own square, mapped
    into the bitmap by the tag's homography (`cv2.perspectiveTransform`) and read there (nearest)."""
    n = SUPERSAMPLING
    canvas = np.full((height * n, width * n), BACKGROUND, np.float32)
    side = TAG_CELLS * CELL_PX
    margin = PLATE_CELLS * CELL_PX
    square = square_corners(side, 0.0)
    # Homographies from image pixels to each tag's bitmap, and the canvas box the plates cover.
    to_bitmap = [cv2.getPerspectiveTransform(np.float32(t["corners"]), square) for t in tags]
    plate_uv = [
        cv2.perspectiveTransform(square_corners(side + 2 * margin, -margin)[None], np.linalg.inv(h))[0]
        for h in to_bitmap
    ]
    if not tags:
        return canvas
    lo = np.floor(np.min([p.min(axis=0) for p in plate_uv], axis=0)).astype(int) - 1
    hi = np.ceil(np.max([p.max(axis=0) for p in plate_uv], axis=0)).astype(int) + 2
    u0, v0 = np.maximum(lo, 0)
    u1, v1 = min(hi[0], width), min(hi[1], height)
    if u0 >= u1 or v0 >= v1:
        return canvas
    rows, cols = (v1 - v0) * n, (u1 - u0) * n
    # Sub-pixel (i, j) of the box covers [u − ½ + j/n, u − ½ + (j + 1)/n] (pixel u = j // n).
    x = (np.arange(cols)[None, :] + rng.random((rows, cols))) / n - 0.5 + u0
    y = (np.arange(rows)[:, None] + rng.random((rows, cols))) / n - 0.5 + v0
    points = np.stack([x, y], axis=-1).reshape(1, -1, 2)
    box = canvas[v0 * n : v1 * n, u0 * n : u1 * n]
    at = []
    for h in to_bitmap:
        b = cv2.perspectiveTransform(points, h)[0].reshape(rows, cols, 2)
        at.append(np.floor(b + 0.5).astype(np.int64))  # the bitmap pixel whose square holds it
    for a in at:
        on_plate = np.all((a >= -margin) & (a < side + margin), axis=-1)
        box[on_plate] = WHITE
    for t, a in zip(tags, at):
        bitmap = BLACK + (WHITE - BLACK) * tag_bitmap(t["id"], orientation).astype(np.float32) / 255.0
        inside = np.all((a >= 0) & (a < side), axis=-1)
        box[inside] = bitmap[a[..., 1][inside], a[..., 0][inside]]
    return canvas


def render(tags: list[dict], width: int, height: int, orientation: int, rng, sampling: str = "jittered") -> np.ndarray:
    if sampling == "grid":
        canvas = render_grid(tags, width, height, orientation)
    else:
        canvas = render_jittered(tags, width, height, orientation, rng)
    pixels = cv2.resize(canvas, (width, height), interpolation=cv2.INTER_AREA)
    pixels = cv2.GaussianBlur(pixels * 255.0, (0, 0), BLUR_SIGMA_PX)
    pixels += rng.normal(0.0, NOISE, pixels.shape)
    return np.clip(np.rint(pixels), 0, 255).astype(np.uint8)


def orientation_for(digsight: str, work: Path) -> int:
    """Which of the eight symmetries of OpenCV's bitmap AprilTag decodes with its corners where
    this script put AprilTag's corners 0–3: found by rendering one tag and detecting it."""
    corners = [[200.0, 440.0], [440.0, 440.0], [440.0, 200.0], [200.0, 200.0]]
    for orientation in range(8):
        image = render([{"id": 3, "corners": corners}], 640, 640, orientation, np.random.default_rng(0))
        path = work / f"orientation-{orientation}.png"
        cv2.imwrite(str(path), image)
        out = subprocess.run([digsight, "detect", str(path)], capture_output=True, text=True)
        found = [d for d in json.loads(out.stdout or "{}").get("detections", []) if d["id"] == 3]
        path.unlink()
        if found and np.abs(np.array(found[0]["corners"]) - np.array(corners)).max() < 1.0:
            return orientation
    sys.exit("no orientation of OpenCV's tag36h11 bitmap decodes as AprilTag's tag 3 with its corners")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="a `digsight sim prototype` folder (scene.json, truth.jsonl)")
    ap.add_argument("out", type=Path, help="the folder to create")
    ap.add_argument("--seed", type=int, default=1, help="seeds the sensor noise and the jitter")
    ap.add_argument("--sampling", choices=["jittered", "grid"], default="jittered",
                    help="where each sub-pixel is read: a random point of its square, or its centre")
    ap.add_argument("--digsight", default=str(Path(__file__).resolve().parents[2] / "target/release/digsight"))
    args = ap.parse_args()
    if args.out.exists():
        sys.exit(f"{args.out}: exists; choose a new folder")
    scene = json.loads((args.source / "scene.json").read_text())
    truth = [json.loads(line) for line in (args.source / "truth.jsonl").read_text().splitlines()]
    args.out.mkdir(parents=True)
    orientation = orientation_for(args.digsight, args.out)
    rng = np.random.default_rng(args.seed)
    for camera in scene["cameras"]:
        (args.out / camera["name"]).mkdir()
    for t in truth:
        for camera in scene["cameras"]:
            tags = t["corners"].get(camera["name"], [])
            image = render(tags, camera["width"], camera["height"], orientation, rng, args.sampling)
            cv2.imwrite(str(args.out / camera["name"] / f"{t['frame']:06}.png"), image)
    shutil.copy(args.source / "truth.jsonl", args.out / "truth.jsonl")
    scene["renderer"] = "opencv"
    # The source's detector figures are not these images' (null: not measured; NaN is not JSON).
    unknown = {"rms_px": None}
    scene["corner_error_vs_truth"] = {"apriltag": unknown, "refined": unknown}
    scene["render_settings"] = {
        "tool": f"OpenCV {cv2.__version__}: generateImageMarker, "
        + ("warpPerspective (nearest)" if args.sampling == "grid" else "perspectiveTransform (nearest)")
        + ", resize (area), GaussianBlur",
        "sampling": args.sampling,
        "supersampling": SUPERSAMPLING,
        "blur_sigma_px": BLUR_SIGMA_PX,
        "noise_grey_levels": NOISE,
        "black": BLACK,
        "white": WHITE,
        "background": BACKGROUND,
        "plate_cells": PLATE_CELLS,
        "seed": args.seed,
        "source": str(args.source),
    }
    (args.out / "scene.json").write_text(json.dumps(scene, indent=1))
    print(f"{args.out}: {len(truth)} frames of {len(scene['cameras'])} cameras drawn by OpenCV (bitmap symmetry {orientation})")


if __name__ == "__main__":
    main()
