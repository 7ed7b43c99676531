"""Vision: full-frame detection, window tracking, accuracy in pixels and in the world, against cv2.HoughCircles.

Frames: the filip2015 camera at 640 x 480 (f = 800 px) and the same view at 1280 x 1024
(f = 1600 px), 1 and 3 balls (blue; blue, red, green) at random positions over the whole bowl
(flat and rim), rendered by ``magman.vision.Renderer`` with exact ground truth: "clean" (no
sensor noise, still shaded, highlighted and quantized to 8 bits) and "noisy" (sigma 1.5 DN).

Timed per frame (median over the frames, after a warm-up):
* ``BallTracker.detect`` (coarse grid + sub-pixel refinement of every ball, full frame), pixels only;
* the world mapping of a frame's detections (``cast_to_surface`` with the perspective correction);
* ``BallTracker.update`` once locked on (window-only tracking), per ball, pixels only ("track"), and
  with the world mapping of its detections ("track+world": ``BallLocator.locate``, what the loop and
  the runtime call per frame);
* the thesis detector (``thesis_detect``, 1 ball);
* the peer, in the same run on the same frames: ``cv2.HoughCircles`` (HOUGH_GRADIENT, dp = 1) on the
  median-blurred saturation channel, colour conversion included, radius range +-20 %.
Accuracy: mean distance to the true blob centroid (px); world error (mm) of the ball centre from
``cast_to_surface(..., ball_radius)`` on the flat and on the rim. Ratios Hough / ours for time
and error.

Targets: full frame <= 1 ms (640 x 480) and <= 3 ms (1280 x 1024) for one ball, tracking <= 0.1 ms
per ball, mean error <= 0.05 px on clean renders, world error <= 0.2 mm on the rim, >= 5x faster
and more accurate than HoughCircles. Exit status 1 only if the tracker misses balls or its mean error
exceeds 0.2 px (timings are noisy on shared machines and are reported, not enforced).
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from magman import config
from magman.geometry import centre_profile
from magman.vision import BallLocator, BallTracker, CameraModel, Renderer, cast_to_surface
from magman.vision.annotate import error_statistics, hough_annotate
from magman.vision.detection import thesis_detect

FRAMES = 16
COLORS = ["blue", "red", "green"]


def cameras(platform):
    base = CameraModel.from_config(platform.camera)
    big = CameraModel(
        K=[[1600.0, 0.0, 639.5], [0.0, 1600.0, 511.5], [0.0, 0.0, 1.0]], dist=base.dist, R=base.R, t=base.t,
        resolution=(1280, 1024),
    )
    return {"640x480": base, "1280x1024": big}


def layouts(rng, profile, count, balls, spacing):
    result = []
    while len(result) < count:
        rho = profile.rho_max * 0.92 * np.sqrt(rng.uniform(size=balls))
        phi = rng.uniform(0, 2 * np.pi, balls)
        xy = np.column_stack([rho * np.cos(phi), rho * np.sin(phi)])
        if balls > 1 and np.min(np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(balls)) < spacing:
            continue
        result.append(profile.point_xy(xy))
    return result


def median_time(function, items, repeat=3):
    times = []
    for item in items:
        best = np.inf
        for _ in range(repeat):
            start = time.perf_counter()
            function(item)
            best = min(best, time.perf_counter() - start)
        times.append(best)
    return float(np.median(times))


def run_case(name, camera, platform, profile, balls, noise, rng):
    radius = platform.ball.radius
    renderer = RENDERERS.setdefault((name, noise), Renderer(camera, platform.surface, radius, noise=noise, seed=7))
    colors = COLORS[:balls]
    frames = [renderer.render(c, colors) for c in layouts(rng, profile, FRAMES, balls, 2.2 * radius)]
    # Pixel detection and world mapping are timed apart: the tracker without a profile stops at pixels.
    mapper = BallTracker(colors, camera=camera, profile=profile, ball_radius=radius)
    tracker = BallTracker(colors, camera=camera, ball_radius=radius)
    tracker.detect(frames[0].image)  # compile / load kernels
    detections = [mapper.detect(f.image) for f in frames]
    full_time = median_time(lambda f: tracker.detect(f.image), frames)
    pixels = np.array([[d.u, d.v] for d in detections[0]])
    world_time = median_time(lambda p: cast_to_surface(camera, p, profile, ball_radius=radius), [pixels] * 10)

    # Window-only tracking: lock on each frame, then time the next update on it.
    def locked_update_time(update, reset):
        times = []
        for f in frames:
            reset()
            update(f.image)
            best = np.inf
            for _ in range(3):
                start = time.perf_counter()
                update(f.image)
                best = min(best, time.perf_counter() - start)
            times.append(best)
        return float(np.median(times)) / balls

    track_time = locked_update_time(tracker.update, tracker.reset)
    locator = BallLocator(platform.with_ball_count(balls), camera)
    locator.locate(frames[0].image)
    locate_time = locked_update_time(locator.locate, locator.reset)

    stats, _ = error_statistics([[(d.u, d.v) for d in ds] for ds in detections], [f.pixels for f in frames], 10.0)
    world = {"flat": [], "rim": []}
    for f, ds in zip(frames, detections):
        for d in ds:
            i = colors.index(d.color)
            error = np.linalg.norm(d.world - f.centres[i]) * 1e3
            world["rim" if np.hypot(*f.centres[i, :2]) > platform.surface.flat_radius else "flat"].append(error)
    pixel_radius = float(np.median([f.radii.mean() for f in frames]))

    def hough(f):
        return hough_annotate(f.image, (0.8 * pixel_radius, 1.2 * pixel_radius), max_circles=balls)

    hough_time = median_time(hough, frames, repeat=1)
    hough_stats, _ = error_statistics([hough(f)[:, :2] for f in frames], [f.pixels for f in frames], 10.0)
    result = {
        "full_ms": full_time * 1e3,
        "world_ms": world_time * 1e3,
        "track_ms_per_ball": track_time * 1e3,
        "locate_ms_per_ball": locate_time * 1e3,
        "px_mean": stats.mean_abs,
        "px_max": stats.max,
        "found": f"{stats.matched}/{stats.references}",
        "false_pos": stats.false_positives,
        "world_flat_mm": float(np.mean(world["flat"])) if world["flat"] else float("nan"),
        "world_rim_mm": float(np.mean(world["rim"])) if world["rim"] else float("nan"),
        "world_rim_max_mm": float(np.max(world["rim"])) if world["rim"] else float("nan"),
        "hough_ms": hough_time * 1e3,
        "hough_px_mean": hough_stats.mean_abs,
        "hough_found": f"{hough_stats.matched}/{hough_stats.references}",
    }
    if balls == 1:
        thesis_time = median_time(lambda f: thesis_detect(f.image, colors, pixel_radius), frames, repeat=1)
        thesis_found = [[(d.u, d.v) for d in thesis_detect(f.image, colors, pixel_radius)] for f in frames]
        thesis_stats, _ = error_statistics(thesis_found, [f.pixels for f in frames], 10.0)
        result.update(thesis_ms=thesis_time * 1e3, thesis_px_mean=thesis_stats.mean_abs)
    ok = stats.matched == stats.references and stats.mean_abs <= 0.2
    return result, ok


RENDERERS: dict = {}


def main() -> int:
    platform = config.load("filip2015")
    profile = centre_profile(platform.surface, platform.ball.radius)
    cv2.setNumThreads(1)  # like-for-like single-thread comparison
    gauge = np.random.default_rng(0).random(1_000_000)
    load_ms = median_time(lambda a: a.sum(), [gauge] * 20) * 1e3
    print(f"load gauge: numpy sum of 1e6 doubles {load_ms:.3f} ms (about 0.3-0.5 ms on an idle core)")
    all_ok = True
    rows = []
    for name, camera in cameras(platform).items():
        for balls in (1, 3):
            for noise, label in ((0.0, "clean"), (1.5, "noisy")):
                rng = np.random.default_rng(balls * 10 + int(noise))
                result, ok = run_case(name, camera, platform, profile, balls, noise, rng)
                all_ok &= ok
                rows.append((name, balls, label, result))
                r = result
                print(
                    f"{name:>9} balls={balls} {label:5}: full {r['full_ms']:6.3f} ms, "
                    f"track {r['track_ms_per_ball']:6.3f} ms/ball "
                    f"(+world {r['locate_ms_per_ball']:.3f}), "
                    f"world map {r['world_ms']:.3f} ms, "
                    f"err {r['px_mean']:.4f} px (max {r['px_max']:.3f}, found {r['found']}, false+ {r['false_pos']}), "
                    f"world flat {r['world_flat_mm']:.4f} mm rim {r['world_rim_mm']:.4f} mm "
                    f"(max {r['world_rim_max_mm']:.4f}) | "
                    f"Hough {r['hough_ms']:6.2f} ms err {r['hough_px_mean']:.3f} px found {r['hough_found']} | "
                    f"speed x{r['hough_ms'] / r['full_ms']:.1f}, accuracy x{r['hough_px_mean'] / r['px_mean']:.1f}"
                    + (f" | thesis {r['thesis_ms']:.2f} ms err {r['thesis_px_mean']:.3f} px"
                       if "thesis_ms" in r else ""),
                    flush=True,
                )
    camera = CameraModel.from_config(platform.camera)
    pixel = camera.project(profile.point_xy(np.array([[0.07, 0.02]])))
    plain_ms = median_time(lambda p: cast_to_surface(camera, p, profile), [pixel] * 20) * 1e3
    radius = platform.ball.radius
    cast_ms = median_time(lambda p: cast_to_surface(camera, p, profile, ball_radius=radius), [pixel] * 20) * 1e3
    print(
        f"cast_to_surface, one pixel: {plain_ms:.3f} ms; "
        f"with the perspective (blob-centroid) correction: {cast_ms:.3f} ms"
    )

    print("\ntargets (clean renders; the full-frame limits are for one ball):")
    for name, balls, label, r in rows:
        if balls == 3 and label == "clean":
            print(
                f"  {name}, 3 balls: full {r['full_ms']:.3f} ms; track {r['track_ms_per_ball']:.3f} ms/ball (<= 0.1) "
                f"{'ok' if r['track_ms_per_ball'] <= 0.1 else 'MISS'}; "
                f"vs Hough: x{r['hough_ms'] / r['full_ms']:.1f} faster, "
                f"x{r['hough_px_mean'] / r['px_mean']:.1f} more accurate (>= 5)"
            )
        if balls == 1 and label == "clean":
            limit = 1.0 if name == "640x480" else 3.0
            print(
                f"  {name}: full {r['full_ms']:.3f} ms (<= {limit}) {'ok' if r['full_ms'] <= limit else 'MISS'}; "
                f"track {r['track_ms_per_ball']:.3f} ms (<= 0.1) {'ok' if r['track_ms_per_ball'] <= 0.1 else 'MISS'}; "
                f"error {r['px_mean']:.4f} px (<= 0.05) {'ok' if r['px_mean'] <= 0.05 else 'MISS'}; "
                f"rim {r['world_rim_mm']:.4f} mm (<= 0.2) {'ok' if r['world_rim_mm'] <= 0.2 else 'MISS'}; "
                f"vs Hough: x{r['hough_ms'] / r['full_ms']:.1f} faster, "
                f"x{r['hough_px_mean'] / r['px_mean']:.1f} more accurate (>= 5)"
            )
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
