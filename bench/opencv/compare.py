#!/usr/bin/env python3
"""digsight against the pipeline a user would otherwise write, on the same rendered frames.

Issue 8, item 5. On frames of the prototype geometry (shared/scenes/prototype.md) rendered by
`digsight sim prototype` (the stick marker jittered per frame: fresh height, yaw and sensor
noise), this runs

  (a) digsight's estimator: the real release binary, `digsight estimate` (end to end, from the
      folder) and `digsight sim bench` (compute-only, frames decoded into memory first);
  (b) OpenCV: the ArUco detector with the AprilTag 36h11 dictionary, `cv2.solvePnP` per camera
      per tag with SOLVEPNP_IPPE_SQUARE, and the camera-camera chaining
        T_world_stickmarker = T_world_benchmark · T_benchcam_benchmark⁻¹ · T_benchcam_stickcam
                              · T_stickcam_stickmarker
      with the rig's known extrinsics (from the site file, via the render's scene.json);

and prints a markdown table: frames per second, the stick marker's depth error (the error of
its centre's world height Z: RMS and 95th percentile of |error|) and the ratios.

Install:   pip install opencv-python-headless numpy        (CPython >= 3.9)
Build:     cargo build --release -p digsight               (the script runs it if the binary
                                                             is missing)
Run:       python3 bench/opencv/compare.py --distance 10 --frames 60

See bench/opencv/README.md for what is timed, the thread counts and what is (un)fair.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import platform
import re
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

try:
    import cv2
    import numpy as np
except ImportError as e:  # say how to get it rather than a bare traceback
    sys.exit(f"{e}: install with `pip install opencv-python-headless numpy`")

REPO = Path(__file__).resolve().parents[2]

# ----------------------------------------------------------------------------------------------
# small geometry helpers (4x4 homogeneous matrices, T_a_b maps b to a)


def inv(t: np.ndarray) -> np.ndarray:
    r, p = t[:3, :3], t[:3, 3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ p
    return out


def from_rvec(rvec, tvec) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    t[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
    return t


def translation(v) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = v
    return t


def mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """Mean of rigid poses: translations averaged, rotations by the chordal L2 mean (SVD)."""
    if len(poses) == 1:
        return poses[0]
    m = sum(p[:3, :3] for p in poses)
    u, _, vt = np.linalg.svd(m)
    r = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = np.mean([p[:3, 3] for p in poses], axis=0)
    return out


# ----------------------------------------------------------------------------------------------
# the OpenCV pipeline


# OpenCV's corner k is AprilTag's corner APRILTAG_FROM_OPENCV[k] (see OpenCvPipeline).
APRILTAG_FROM_OPENCV = [1, 0, 3, 2]


class OpenCvPipeline:
    """What a competent user writes with OpenCV: detect, solvePnP per camera, chain the rig.

    Corners: OpenCV's ArUco order is clockwise in the image from the tag's "top-left" as its
    APRILTAG_36h11 dictionary orients the code, which is the AprilTag library's bottom-right:
    measured on these renders, OpenCV's corners [0, 1, 2, 3] are AprilTag's [1, 0, 3, 2]
    (AprilTag's order, which scene.json and truth.jsonl use, is bottom-left, bottom-right,
    top-right, top-left of the upright tag, counter-clockwise in the image). `detect` reorders
    them, and the script refuses to go on if they do not then match the true corners. A user
    surveying the benchmark in OpenCV's own tag frame needs the same one-off 180° turn; here the
    survey is the site's. The tag's corners in digsight's marker frame (x right, y down), in
    AprilTag order, are exactly SOLVEPNP_IPPE_SQUARE's required object points
    [-s/2, s/2, 0], [s/2, s/2, 0], [s/2, -s/2, 0], [-s/2, -s/2, 0], so the poses come out in the
    same marker frame as the site's surveyed pose.
    """

    def __init__(self, scene: dict, refine: str):
        self.scene = scene
        self.refine = refine
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = {
            "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
            "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
            "none": cv2.aruco.CORNER_REFINE_NONE,
        }[refine]
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        # One detector per camera: they may run on two threads at once.
        self.detectors = {
            c["name"]: cv2.aruco.ArucoDetector(dictionary, params) for c in scene["cameras"]
        }
        self.cameras = {c["name"]: c for c in scene["cameras"]}
        self.k = {}
        self.dist = {}
        for c in scene["cameras"]:
            self.k[c["name"]] = np.array(
                [[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], dtype=np.float64
            )
            self.dist[c["name"]] = np.array(c["distortion"], dtype=np.float64)
        stick = scene["stick"]
        markers = {m["name"]: m for m in scene["markers"]}
        self.stick_marker = markers[stick["marker"]]
        self.stick_camera = stick["camera"]
        # The benchmark: the surveyed (world-fixed) marker; its camera: the other one.
        fixed = [m for m in scene["markers"] if m["t_world_marker"] is not None]
        if len(fixed) != 1:
            raise SystemExit(f"expected one surveyed benchmark marker, found {len(fixed)}")
        self.benchmark = fixed[0]
        self.t_world_benchmark = np.array(self.benchmark["t_world_marker"])
        others = [c for c in scene["cameras"] if c["name"] != self.stick_camera]
        self.bench_camera = others[0]["name"]
        # The rig's calibration: both cameras on the cab, T_benchcam_stickcam.
        cam = self.cameras
        if cam[self.bench_camera]["body"] != cam[self.stick_camera]["body"]:
            raise SystemExit("the two cameras must be on one rig (body)")
        self.t_benchcam_stickcam = inv(np.array(cam[self.bench_camera]["t_body_camera"])) @ np.array(
            cam[self.stick_camera]["t_body_camera"]
        )
        self.bench_tags = {t["id"]: t for t in self.benchmark["tags"]}
        self.stick_tags = {t["id"]: t for t in self.stick_marker["tags"]}
        if len(self.stick_tags) != 1:
            raise SystemExit("the script handles a single-tag stick marker")
        self.square = {
            s: np.array(
                [[-s / 2, s / 2, 0], [s / 2, s / 2, 0], [s / 2, -s / 2, 0], [-s / 2, -s / 2, 0]],
                dtype=np.float64,
            )
            for s in {self.benchmark["tag_size"], self.stick_marker["tag_size"]}
        }

    def detect(self, camera: str, image: np.ndarray) -> dict[int, np.ndarray]:
        """id -> 4x2 corners in AprilTag's order."""
        corners, ids, _ = self.detectors[camera].detectMarkers(image)
        if ids is None:
            return {}
        return {int(i): c.reshape(4, 2)[APRILTAG_FROM_OPENCV].astype(np.float64) for i, c in zip(ids.ravel(), corners)}

    def tag_pose(self, camera: str, corners: np.ndarray, size: float) -> np.ndarray | None:
        """T_camera_tag (tag frame: centred, digsight's axes) by IPPE_SQUARE."""
        ok, rvec, tvec = cv2.solvePnP(
            self.square[size], corners, self.k[camera], self.dist[camera], flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        return from_rvec(rvec, tvec) if ok else None

    def benchmark_pose(self, found: dict[int, np.ndarray], solver: str) -> np.ndarray | None:
        """T_benchcam_benchmark from the benchmark's tags seen by the bench camera."""
        cam = self.bench_camera
        seen = [i for i in found if i in self.bench_tags]
        if not seen:
            return None
        size = self.benchmark["tag_size"]
        if len(seen) == 1 or solver == "per-tag":
            # IPPE_SQUARE per tag, each moved to the board frame, averaged.
            poses = []
            for i in seen:
                t = self.tag_pose(cam, found[i], size)
                if t is not None:
                    poses.append(t @ translation(-np.array(self.bench_tags[i]["centre"])))
            return mean_pose(poses) if poses else None
        # A board: every seen corner in one solvePnP (planar IPPE, then Levenberg-Marquardt on
        # the reprojection error), as cv2.aruco's Board.matchImagePoints + solvePnP would do.
        obj = np.concatenate([np.array(self.bench_tags[i]["corners"], dtype=np.float64) for i in seen])
        img = np.concatenate([found[i] for i in seen])
        ok, rvec, tvec = cv2.solvePnP(obj, img, self.k[cam], self.dist[cam], flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, self.k[cam], self.dist[cam], rvec, tvec)
        return from_rvec(rvec, tvec)

    def observe(self, images: dict[str, np.ndarray], pool=None) -> dict[str, dict[int, np.ndarray]]:
        if pool is None:
            return {c: self.detect(c, im) for c, im in images.items()}
        jobs = {c: pool.submit(self.detect, c, im) for c, im in images.items()}
        return {c: j.result() for c, j in jobs.items()}

    def solve(self, found: dict[str, dict[int, np.ndarray]], solver: str = "board", offset: float = 0.0):
        """World centre of the stick marker from every camera's detections, or None.

        `offset` is added to every corner first (the APRILTAG refinement's half-pixel fix)."""
        if offset:
            found = {c: {i: k + offset for i, k in tags.items()} for c, tags in found.items()}
        t_bc_bm = self.benchmark_pose(found.get(self.bench_camera, {}), solver)
        (stick_id,) = self.stick_tags
        stick_corners = found.get(self.stick_camera, {}).get(stick_id)
        if t_bc_bm is None or stick_corners is None:
            return None
        t_sc_sm = self.tag_pose(self.stick_camera, stick_corners, self.stick_marker["tag_size"])
        if t_sc_sm is None:
            return None
        t_world_stick = self.t_world_benchmark @ inv(t_bc_bm) @ self.t_benchcam_stickcam @ t_sc_sm
        return t_world_stick[:3, 3].copy()

    def estimate(self, images: dict[str, np.ndarray], pool=None):
        """What is timed: detection in every camera, then the board solve and the chain."""
        found = self.observe(images, pool)
        return self.solve(found), found


# ----------------------------------------------------------------------------------------------
# running things


def run(cmd: list[str], cpus: set[int] | None = None, **kw) -> subprocess.CompletedProcess:
    preexec = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
    out = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=preexec, **kw)
    if out.returncode != 0:
        sys.exit(f"`{shlex.join(cmd)}` failed ({out.returncode}):\n{out.stderr}")
    return out


def ensure_binary(binary: Path) -> None:
    if binary.exists():
        return
    print(f"{binary} missing: cargo build --release -p digsight", file=sys.stderr)
    subprocess.run(["cargo", "build", "--release", "-p", "digsight"], cwd=REPO, check=True)


def load_folder(folder: Path, cameras: list[str]) -> list[tuple[int, dict[str, Path]]]:
    frames: dict[int, dict[str, Path]] = {}
    for c in cameras:
        for p in sorted((folder / c).iterdir()):
            if p.stem.isdigit():
                frames.setdefault(int(p.stem), {})[c] = p
    return sorted(frames.items())


def depth_stats(errors: list[float]) -> dict:
    e = np.abs(np.array(errors))
    return {
        "n": len(errors),
        "rms": float(np.sqrt(np.mean(e**2))) if len(e) else float("nan"),
        "p95": float(np.percentile(e, 95)) if len(e) else float("nan"),
        "mean": float(np.mean(errors)) if len(e) else float("nan"),
    }


def digsight_accuracy(estimate_output: str, stick_body: str, truth: dict) -> dict:
    """Depth errors of the stick marker from `digsight estimate`'s lines, and digsight's own σ."""
    err, var, var_img, lost = [], [], [], 0
    for line in map(json.loads, estimate_output.splitlines()):
        body = next((b for b in line["bodies"] if b["name"] == stick_body), None)
        if line["status"] != "ok" or body is None:
            lost += 1
            continue
        err.append(body["position"][2] - truth[line["frame"]]["centre"][2])
        zz = body["covariance"][2][2]
        cal = (body.get("calibration_covariance") or [[0.0] * 3] * 3)[2][2]
        var.append(zz)
        var_img.append(zz - cal)
    return {
        "stats": depth_stats(err),
        "lost": lost,
        "predicted": float(np.sqrt(np.mean(var))) if var else float("nan"),
        "predicted_img": float(np.sqrt(np.mean(var_img))) if var_img else float("nan"),
    }


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{model}, {os.cpu_count()} logical cores ({len(os.sched_getaffinity(0))} usable), "
        f"{platform.system()} {platform.release()}, Python {platform.python_version()}, "
        f"OpenCV {cv2.__version__}, NumPy {np.__version__}"
    )


def time_opencv(pipe: OpenCvPipeline, frames, images, pool, end_to_end: bool):
    """Per-frame seconds and each frame's detections; the images are decoded inside the clock
    only when `end_to_end`."""
    seconds, detections = [], {}
    for n, paths in frames:
        start = time.perf_counter()
        if end_to_end:
            ims = {c: cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for c, p in paths.items()}
        else:
            ims = images[n]
        _, found = pipe.estimate(ims, pool)
        seconds.append(time.perf_counter() - start)
        detections[n] = found
    return seconds, detections


def opencv_accuracy(pipe: OpenCvPipeline, detections, truth, solver: str, offset: float):
    """Depth errors, frames lost and the corners' RMS error per coordinate against the truth."""
    errors, lost, corner_sq, corners = [], 0, 0.0, 0
    for n, found in detections.items():
        centre = pipe.solve(found, solver, offset)
        if centre is None:
            lost += 1
        else:
            errors.append(centre[2] - truth[n]["centre"][2])
        for c, tags in found.items():
            true = {t["id"]: np.array(t["corners"]) for t in truth[n]["corners"].get(c, [])}
            for i, k in tags.items():
                if i in true:
                    corner_sq += float(np.sum((k + offset - true[i]) ** 2))
                    corners += 4
    sigma_u = (corner_sq / (2 * corners)) ** 0.5 if corners else float("nan")
    if sigma_u > 2.0:
        sys.exit(f"OpenCV's corners are {sigma_u:.1f} px (RMS) from the truth: the corner order is wrong")
    return errors, sigma_u, lost


# The OpenCV rows: (label, corner refinement, benchmark solver, corner offset). Rows with the same
# refinement share one timed detection pass; the solvers differ by a solvePnP or two (≪ 1 ms).
VARIANTS = [
    ("SUBPIX", "subpix", "board", 0.0),
    ("SUBPIX, benchmark per tag", "subpix", "per-tag", 0.0),
    ("APRILTAG", "apriltag", "board", 0.0),
    ("APRILTAG, corners −0.5 px", "apriltag", "board", -0.5),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--distance", type=float, default=10.0, help="d: the stick marker at (0.5, d, 1.0), m")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--layout", choices=["a", "b"], default="b")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--renderer",
        choices=["outdoor", "clean", "analytic"],
        default="outdoor",
        help="how the frames are made (`digsight sim prototype --renderer`): the supersampling renderer's "
        "outdoor or clean camera, or the independent analytic renderer (clean camera)",
    )
    ap.add_argument("--static", action="store_true",
                    help="the stick marker at one pose in every frame (fresh sensor noise only)")
    ap.add_argument("--cycle", action="store_true",
                    help="the stick marker over prototype.md's dig cycle (`sim prototype --cycle`; --distance unused)")
    ap.add_argument("--accuracy-only", action="store_true", help="no timing: accuracy columns only")
    ap.add_argument("--folder", type=Path, help="frame folder (rendered there if it has no scene.json)")
    ap.add_argument("--repeat", type=int, default=3, help="compute-only timed passes (median per frame)")
    ap.add_argument(
        "--cores",
        choices=["1", "all", "both"],
        default="both",
        help="1: both pipelines pinned to one CPU; all: every CPU, a thread per camera for both",
    )
    ap.add_argument("--no-apriltag", action="store_true", help="skip OpenCV's (slow) CORNER_REFINE_APRILTAG")
    ap.add_argument(
        "--noise-threshold",
        type=int,
        default=40,
        help="also run digsight with [detector] min_white_black_diff fixed at N instead of the site's "
        "(\"auto\" in the shipped sites: from each image); 0: skip",
    )
    ap.add_argument("--digsight", type=Path, default=REPO / "target/release/digsight")
    ap.add_argument("--json", type=Path, help="also write every figure here")
    args = ap.parse_args()

    ensure_binary(args.digsight)
    digsight = str(args.digsight)
    if args.static and args.cycle:
        sys.exit("--static and --cycle: choose one")
    still = "-static" if args.static else ""
    where = "cycle" if args.cycle else f"{args.distance:g}m"
    folder = args.folder or REPO / (f"target/bench-opencv/{args.renderer}-{args.layout}-{where}{still}-"
                                    f"{args.frames}f-seed{args.seed}")
    commands = []
    if not (folder / "scene.json").exists():
        cmd = [digsight, "sim", "prototype", "--layout", args.layout,
               *(["--cycle"] if args.cycle else ["--distance", f"{args.distance:g}"]),
               "--frames", str(args.frames), "--seed", str(args.seed), "--renderer", args.renderer,
               "--out", str(folder)]
        if args.static:
            cmd += ["--height-jitter", "0", "--yaw-jitter-deg", "0"]
        print(run(cmd).stdout.strip(), file=sys.stderr)
    scene = json.loads((folder / "scene.json").read_text())
    site = ["--layout", scene["layout"]] if scene["layout"] else ["--config", scene["config"]]
    redrawn = scene.get("renderer") == "opencv"
    # A redrawn folder's frames come from its source folder's `sim prototype`, then opencv_render.
    made = Path(scene["render_settings"]["source"]) if redrawn else folder
    pose = (["--cycle"] if scene.get("cycle") else
            ["--distance", f"{scene['distance_m']:g}", "--height-jitter", f"{scene['height_jitter_m']:g}",
             "--yaw-jitter-deg", f"{scene['yaw_jitter_deg']:g}"])
    commands.append(shlex.join([digsight, "sim", "prototype", *site, *pose, "--frames", str(scene["frames"]),
                                "--seed", str(scene["seed"]), "--renderer",
                                "clean" if redrawn else scene.get("renderer", "outdoor"), "--out", str(made)]))
    if redrawn:
        settings = scene["render_settings"]
        commands.append(shlex.join(["python3", "bench/opencv/opencv_render.py", str(made), str(folder),
                                    "--seed", str(settings["seed"]), "--sampling", settings.get("sampling", "grid")]))
    truth = {t["frame"]: t for t in map(json.loads, (folder / "truth.jsonl").read_text().splitlines())}
    config = scene["config"]
    cameras = [c["name"] for c in scene["cameras"]]
    frames = load_folder(folder, cameras)
    images = {n: {c: cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for c, p in paths.items()} for n, paths in frames}
    stick_body = scene["stick"]["body"]
    variants = [v for v in VARIANTS if not (args.no_apriltag and v[1] == "apriltag")]
    if len(OpenCvPipeline(scene, "none").bench_tags) == 1:  # one benchmark tag: nothing to average
        variants = [v for v in variants if v[2] != "per-tag"]
    refinements = sorted({v[1] for v in variants}, key=["subpix", "apriltag"].index)

    # --- digsight accuracy (and its own prediction of it), from the real `digsight estimate`,
    # with the site file as it is and, if asked, with the detector's noise threshold set for
    # these renders' noise (the only setting changed; written beside the frames).
    configs = {"digsight": config}
    if args.noise_threshold:
        text = Path(config).read_text()
        tuned, n = re.subn(r'(?m)^min_white_black_diff\s*=\s*(\d+|"auto")',
                           f"min_white_black_diff = {args.noise_threshold}", text)
        if n != 1:
            sys.exit(f'{config}: expected one `min_white_black_diff = N` (or "auto") line to vary')
        variant = folder / f"{Path(config).stem}-min-white-black-diff-{args.noise_threshold}.toml"
        variant.write_text(tuned)
        configs[f"digsight, min_white_black_diff {args.noise_threshold}"] = str(variant)
        # The speed end of digsight's own trade: AprilTag 3's corners as they come, without the
        # edge refinement (half the time per frame at this threshold).
        fast, n = re.subn(r"(?ms)^(\[refine\][^\[]*?^enabled\s*=\s*)true", r"\1false", tuned)
        if n != 1:
            sys.exit(f"{config}: expected one `[refine]` table with `enabled = true` to vary")
        variant = folder / f"{Path(config).stem}-min-white-black-diff-{args.noise_threshold}-unrefined.toml"
        variant.write_text(fast)
        configs[f"digsight, min_white_black_diff {args.noise_threshold}, no edge refinement"] = str(variant)
    digsight_runs = {}
    for name, cfg in configs.items():
        est_cmd = [digsight, "estimate", "--config", cfg, "--frames", str(folder)]
        commands.append(shlex.join(est_cmd))
        digsight_runs[name] = digsight_accuracy(run(est_cmd).stdout, stick_body, truth) | {"estimate": est_cmd}

    # OpenCV's own worker threads: none; where two cores are used, a thread per camera instead,
    # as digsight does (detectMarkers and solvePnP release the GIL).
    cv2.setNumThreads(1)
    pipes = {r: OpenCvPipeline(scene, r) for r in refinements}
    detections = {}
    all_cpus = os.sched_getaffinity(0)
    modes = {"1": [("1 core", {min(all_cpus)})], "all": [(f"{len(all_cpus)} cores", all_cpus)]}
    modes["both"] = modes["1"] + modes["all"]
    modes = modes[args.cores]
    if args.accuracy_only:
        modes = []
        for r in refinements:
            _, detections[r] = time_opencv(pipes[r], frames, images, None, end_to_end=False)

    timing: dict = {}
    for cfg in configs.values() if modes else []:
        commands.append(shlex.join([digsight, "sim", "bench", "--config", cfg, "--frames", str(folder), "--repeat", "1"]))
    for mode, cpus in modes:
        os.sched_setaffinity(0, cpus)
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=len(cameras)) if len(cpus) > 1 else None
        t = timing[mode] = {k: {"compute": [], "e2e": []} for k in [*configs, *refinements]}
        # Passes interleaved, so that whatever else the machine does falls on both alike.
        for p in range(args.repeat):
            for name, cfg in configs.items():
                cmd = [digsight, "sim", "bench", "--config", cfg, "--frames", str(folder), "--repeat", "1"]
                out = json.loads(run(cmd, cpus).stdout)
                t[name]["compute"].append(out["seconds_per_frame"][0])
            for r in refinements:
                s, detections[r] = time_opencv(pipes[r], frames, images, pool, end_to_end=False)
                t[r]["compute"].append(s)
        # End to end: one pass each (decoding dominates less than detection; see README).
        for name, result in digsight_runs.items():
            start = time.perf_counter()
            run(result["estimate"], cpus)
            t[name]["e2e"].append(time.perf_counter() - start)
        for r in refinements:
            start = time.perf_counter()
            time_opencv(pipes[r], frames, images, pool, end_to_end=True)
            t[r]["e2e"].append(time.perf_counter() - start)
        if pool:
            pool.shutdown()
    os.sched_setaffinity(0, all_cpus)

    accuracy = {}
    for label, r, solver, offset in variants:
        err, sigma_u, lost = opencv_accuracy(pipes[r], detections[r], truth, solver, offset)
        accuracy[label] = (depth_stats(err), sigma_u, lost, r)

    def fps(t):
        """Compute-only: 1 / median per-frame time over every pass; end to end: frames / the
        pass's wall time."""
        per_frame = statistics.median(x for p in t["compute"] for x in p)
        return 1.0 / per_frame, len(frames) / statistics.median(t["e2e"])

    # --- the tables
    render = scene["corner_error_vs_truth"]
    camera_text = {
        "outdoor": "`RenderSettings::outdoor` (defocus σ 2 px, read noise 8 grey levels, contrast 0.12/0.55, JPEG 75, "
        "cluttered background; a fresh noise seed per image)",
        "clean": "the supersampling renderer's clean camera (4×4 supersampling, Gaussian blur σ 0.6 px on the pixels, "
        "noise σ 2 grey levels, no JPEG, even background; fresh noise per image)",
        "analytic": "the analytic renderer (exact area coverage ⊗ Gaussian PSF σ 0.6 px, noise σ 2 grey levels; "
        "fresh noise per image)",
        "opencv": "OpenCV's own tag drawing (`bench/opencv/opencv_render.py`: "
        f"{scene['render_settings']['tool'] if redrawn else ''}; 4×4 supersampling with "
        f"{scene['render_settings'].get('sampling', 'grid') if redrawn else ''} sub-pixel samples, "
        "blur σ 0.6 px on the pixels, noise σ 2 grey levels)",
    }[scene.get("renderer", "outdoor")]
    cam0 = scene["cameras"][0]
    out = []
    out.append(
        (f"Layout {scene['layout'].upper()}" if scene["layout"] else f"Site {Path(config).name}")
        + (", stick marker over prototype.md's dig cycle (5–12 m out, 2.0–0.3 m high, yaw ±10°, pitch 0–30°), "
           if scene.get("cycle") else
           f", stick marker centred at (0.5, {scene['distance_m']:g}, 1.0) m "
           f"± {scene['height_jitter_m']:g} m height, ± {scene['yaw_jitter_deg']:g}° yaw, ")
        + f"{len(frames)} frames × "
        f"{len(cameras)} cameras {cam0['width']}×{cam0['height']} (f {cam0['fx']:g} px), {camera_text}."
    )
    out.append("")
    head = "| pipeline | corner error (px) | depth RMS | depth p95 | lost |"
    for mode, _ in modes:
        head += f" fps compute, {mode} | fps end to end, {mode} |"
    out.append(head)
    out.append("|" + "---|" * (head.count("|") - 1))

    def row(name, sigma_u, stats, lost, key):
        s = f"| {name} | {sigma_u} | {stats['rms'] * 100:.2f} cm | {stats['p95'] * 100:.2f} cm | {lost} |"
        for mode, _ in modes:
            c, e = fps(timing[mode][key])
            s += f" {c:.1f} | {e:.1f} |"
        return s

    def px(value):
        return "?" if value is None else f"{value:.3f}"

    corners = f"{px(render['apriltag']['rms_px'])} → {px(render['refined']['rms_px'])} refined"
    for name, result in digsight_runs.items():
        unrefined = name.endswith("no edge refinement")
        shown = f"{px(render['apriltag']['rms_px'])} (AprilTag 3)" if unrefined else corners
        out.append(row(name, shown, result["stats"], result["lost"], name))
    for label, (stats, sigma_u, lost, r) in accuracy.items():
        out.append(row(f"OpenCV {label}", f"{sigma_u:.3f}", stats, lost, r))
    out.append("")
    speed_head = "speed ratio digsight / OpenCV (compute; " + "; ".join(m for m, _ in modes) + ")" if modes else "speed"
    out.append(f"| digsight run | vs OpenCV | {speed_head} | depth RMS ratio OpenCV / digsight | p95 ratio |")
    out.append("|---|---|---|---|---|")
    for name, result in digsight_runs.items():
        d = result["stats"]
        for label, (stats, _, _, r) in accuracy.items():
            speed = "; ".join(f"{fps(timing[m][name])[0] / fps(timing[m][r])[0]:.2f}×" for m, _ in modes) or "–"
            out.append(f"| {name} | {label} | {speed} | {stats['rms'] / d['rms']:.2f}× | {stats['p95'] / d['p95']:.2f}× |")
    out.append("")
    shipped = digsight_runs["digsight"]
    d_stats, predicted, predicted_img = shipped["stats"], shipped["predicted"], shipped["predicted_img"]
    out.append(
        f"digsight's own 1σ of the depth (its covariance; refined corners carry their measured covariance, "
        f"σ_u = 0.2 px of the site file only for unrefined ones): {predicted * 100:.2f} cm (RMS over the frames), "
        f"{predicted_img * 100:.2f} cm of it from the images (the rest is the benchmark's survey σ, which these "
        f"renders do not have). Observed: RMS {d_stats['rms'] * 100:.2f} cm, mean {d_stats['mean'] * 100:+.2f} cm; "
        f"RMS / σ(images) = {d_stats['rms'] / predicted_img:.2f}."
    )
    out.append("")
    out.append(f"Machine: {machine()}.")
    out.append("Commands: " + "; ".join(f"`{c}`" for c in commands)
               + f"; this table: `python3 bench/opencv/compare.py {shlex.join(sys.argv[1:])}`.")
    print("\n".join(out))
    if args.json:
        results = {
            "machine": machine(),
            "folder": str(folder),
            "digsight": {name: {**r["stats"], "sigma_pred": r["predicted"], "sigma_pred_images": r["predicted_img"],
                                "lost": r["lost"], "config": configs[name]} for name, r in digsight_runs.items()},
            "corner_error": render,
            "opencv": {k: {**v[0], "sigma_u": v[1], "lost": v[2], "refine": v[3]} for k, v in accuracy.items()},
            "timing": timing,
        }
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
