"""`magman vision ...` (detect, calibrate, evaluate, render) and `magman figures thesis-ch4`."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import typer

from magman import config
from magman.errors import MagmanError

from .groups import figures_app, vision_app
from .output import console, print_json, print_rows, print_written
from .validation import checked


def _platform_and_camera(preset: str, camera_file: Path | None):
    from magman.vision import CameraModel

    platform = config.load(preset)
    camera = CameraModel.load(camera_file) if camera_file is not None else CameraModel.from_config(platform.camera)
    return platform, camera


def _read_image(path: Path):
    from magman.vision.image_files import read_image

    return read_image(path)


def _table(title: str, rows: list[list[str]]) -> None:
    """A table whose first row is the header."""
    print_rows(title, rows[0], rows[1:])


def _colors(text: str | None) -> list[str] | None:
    return None if not text else [c.strip() for c in text.split(",") if c.strip()]


@vision_app.command("detect")
def detect_command(
    images: list[Path] = typer.Argument(..., help="Image files (BGR/PNG/JPEG...)."),
    camera_file: Path | None = typer.Option(None, "--camera",
                                            help="Camera TOML (K, dist, R, t...); default: the preset's camera."),
    preset: str = typer.Option("filip2015", "--preset",
                               help="Platform preset or TOML (surface and ball radius for the world centre)."),
    balls: int | None = typer.Option(None, "--balls", callback=checked("balls-per-image"),
                                     help="At most this many balls per image (default 4)."),
    colors: str | None = typer.Option(None, "--colors",
                                      help="Comma-separated ball colours, one per ball (default: any of blue, red, "
                                           "green, yellow)."),
    thresholds: str = typer.Option("default", "--thresholds",
                                   help="Colour threshold preset: default, permissive, strict, or a colors.toml "
                                        "(the dashboard's calibration wizard writes one)."),
    detector: str = typer.Option("tracker", "--detector", help="tracker (fast sub-pixel) or thesis (row/column sums)."),
    annotate: Path | None = typer.Option(None, "--annotate",
                                         help="Write each image with its detections and world positions drawn: "
                                              "a PNG file (one image) or a folder (several)."),
    json_output: bool = typer.Option(False, "--json", help="Print JSON (SI: x, y, z in m): one object per image."),
) -> None:
    """Find balls in images: pixel centre (u, v) and world ball centre on the centre surface (table: mm)."""
    from magman.geometry import centre_profile
    from magman.vision import cast_to_surface, detect_balls
    from magman.vision.detection import thesis_detect

    platform, camera = _platform_and_camera(preset, camera_file)
    radius = platform.ball.radius
    profile = centre_profile(platform.surface, radius)
    wanted = _colors(colors)
    results = []
    for path in images:
        image = _read_image(path)
        if image.shape[1] != camera.resolution[0] or image.shape[0] != camera.resolution[1]:
            raise MagmanError(f"{path}: {image.shape[1]}x{image.shape[0]} px but the camera is "
                              f"{camera.resolution[0]}x{camera.resolution[1]}")
        if detector == "tracker":
            found = detect_balls(image, wanted, max_balls=balls, camera=camera, profile=profile, ball_radius=radius,
                                 preset=thresholds)
        elif detector == "thesis":
            pixel_radius = float(camera.sphere_pixel_radius(np.zeros(3), radius))
            found = thesis_detect(image, wanted or ["blue", "red", "green", "yellow"], pixel_radius, preset=thresholds)
            found = sorted(found, key=lambda d: -d.quality)[: balls or 4]
            if found:
                world = cast_to_surface(camera, np.array([[d.u, d.v] for d in found]), profile, ball_radius=radius)
                for d, w in zip(found, world):
                    d.world = w
        else:
            raise MagmanError(f"detector = {detector!r}: must be tracker or thesis")
        results.append({
            "image": str(path),
            "balls": [{k: v for k, v in d.as_dict().items() if k in ("color", "u", "v", "x", "y", "z", "quality")}
                      for d in found],
        })
        if annotate is not None:
            results[-1]["annotated"] = str(_write_annotated(image, results[-1]["balls"], path, annotate,
                                                            several=len(images) > 1))
    if json_output:
        print_json(results)
        return
    for result in results:
        rows = [[b["color"], f"{b['u']:.2f}", f"{b['v']:.2f}", f"{b['x'] * 1e3:.2f}", f"{b['y'] * 1e3:.2f}",
                 f"{b['z'] * 1e3:.2f}", f"{b['quality']:.2f}"]
                for b in result["balls"]]
        _table(result["image"], [["colour", "u px", "v px", "x mm", "y mm", "z mm", "quality"], *rows])
        if "annotated" in result:
            console.print(f"annotated: {result['annotated']}")


def _label(canvas, text: str, origin: tuple[int, int], scale: float) -> None:
    """White text on a dark box (readable on the white bowl and the dark background alike)."""
    import cv2

    font, size, thickness = cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, max(1, int(scale))
    (width, height), base = cv2.getTextSize(text, font, size, thickness)
    x, y = origin
    cv2.rectangle(canvas, (x - 3, y - height - 4), (x + width + 3, y + base + 2), (40, 40, 40), -1)
    cv2.putText(canvas, text, (x, y), font, size, (255, 255, 255), thickness, cv2.LINE_AA)


def _write_annotated(image, balls: list[dict], source: Path, target: Path, *, several: bool) -> Path:
    """The image with a circle, a cross and "colour x, y mm" at every detection; returns the file written."""
    import cv2

    path = target / f"{source.stem}_detections.png" if several or target.is_dir() else target
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas = image.copy()
    scale = max(1.0, canvas.shape[1] / 800.0)
    for ball in balls:
        centre = (int(round(ball["u"])), int(round(ball["v"])))
        cv2.drawMarker(canvas, centre, (255, 255, 255), cv2.MARKER_CROSS, int(12 * scale), max(1, int(scale)))
        cv2.circle(canvas, centre, int(18 * scale), (255, 255, 255), max(1, int(scale)))
        text = f"{ball['color']} ({ball['x'] * 1e3:.1f}, {ball['y'] * 1e3:.1f}) mm"
        _label(canvas, text, (centre[0] + int(22 * scale), centre[1] - int(8 * scale)), scale)
    _label(canvas, f"{len(balls)} ball(s); world = ball centre on the centre surface", (8, int(22 * scale)), scale)
    if not cv2.imwrite(str(path), canvas):
        raise MagmanError(f"--annotate {path}: could not write the image (unknown extension?)")
    return path


def _grid(text: str, name: str, what: str, minimum: int) -> tuple[int, int]:
    """COLUMNSxROWS -> (columns, rows); MagmanError naming the option otherwise."""
    try:
        columns, rows = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise MagmanError(f"{name} = {text!r}: must be COLUMNSxROWS of {what}, "
                          f"e.g. {minimum + 5}x{minimum + 2}") from None
    if columns < minimum or rows < minimum:
        raise MagmanError(f"{name} = {text!r}: needs at least {minimum}x{minimum} {what}")
    return columns, rows


def _pattern(text: str) -> tuple[int, int]:
    return _grid(text, "pattern", "inner corners", 2)


@vision_app.command("calibrate")
def calibrate_command(
    out: Path = typer.Option(..., "--out", help="Camera TOML to write."),
    images: Path | None = typer.Option(None, "--images",
                                       help="Folder of chessboard or ChArUco images for the intrinsics (K, dist)."),
    board: str = typer.Option("chessboard", "--board", help="Calibration target in --images: chessboard or charuco."),
    pattern: str = typer.Option("9x6", "--pattern", help="Inner corners of the chessboard, COLUMNSxROWS."),
    squares: str = typer.Option("7x5", "--squares", help="ChArUco board: squares COLUMNSxROWS."),
    square: float = typer.Option(0.02, "--square", callback=checked("board-square"),
                                 help="Chessboard or ChArUco square size (m)."),
    marker: float | None = typer.Option(None, "--marker", callback=checked("board-marker"),
                                        help="ChArUco marker size (m); default 0.75 of the square."),
    dictionary: str = typer.Option("DICT_5X5_100", "--dictionary", help="ChArUco ArUco dictionary (OpenCV name)."),
    markers: Path | None = typer.Option(None, "--markers",
                                        help="CSV u,v,x,y,z of markers at known world points, for the pose (R, t)."),
    camera_file: Path | None = typer.Option(None, "--camera",
                                            help="Start from this camera (intrinsics if no --images, timing)."),
    preset: str = typer.Option("filip2015", "--preset", help="Platform preset whose camera is the default start."),
    fix_k3: bool = typer.Option(False, "--fix-k3", help="Keep k3 = 0 (advisable with few or flat views)."),
    json_output: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Calibrate intrinsics from chessboard or ChArUco images and/or the platform pose from markers; \
report reprojection errors."""
    from magman.vision.calibration import (
        CharucoSpec,
        calibrate_intrinsics,
        calibrate_intrinsics_charuco,
        fit_plane_homography,
        pose_from_markers,
        read_markers,
    )
    from magman.vision.sources import ImageFolderSource

    if images is None and markers is None:
        raise MagmanError("nothing to calibrate: give --images (intrinsics) and/or --markers (pose)")
    if board not in ("chessboard", "charuco"):
        raise MagmanError(f"board = {board!r}: must be chessboard or charuco")
    _, camera = _platform_and_camera(preset, camera_file)
    report: dict = {"out": str(out)}
    if images is not None:
        frames = [frame.image for frame in ImageFolderSource(images)]
        if not frames:
            raise MagmanError(f"{images}: no images")
        if board == "charuco":
            spec = CharucoSpec(_grid(squares, "squares", "squares", 3), square,
                               0.75 * square if marker is None else marker, dictionary)
            intrinsics = calibrate_intrinsics_charuco(frames, spec, fix_k3=fix_k3)
        else:
            intrinsics = calibrate_intrinsics(frames, _pattern(pattern), square, fix_k3=fix_k3)
        camera = intrinsics.camera(like=camera)
        report["intrinsics"] = {
            "board": board,
            "images": len(frames),
            "used": len(intrinsics.used),
            "rms_px": intrinsics.rms,
            "worst_view_px": float(intrinsics.view_errors.max()),
            "K": intrinsics.K,
            "dist": intrinsics.dist,
        }
    if markers is not None:
        pixels, world = read_markers(markers)
        pose = pose_from_markers(camera, pixels, world)
        camera = camera.with_pose(pose.R, pose.t)
        report["pose"] = {"markers": len(pixels), "rms_px": pose.rms, "max_px": float(pose.errors.max()), "R": pose.R,
                          "t": pose.t, "camera_centre": camera.centre}
        if len(pixels) >= 4:
            _, plane_errors = fit_plane_homography(pixels, world[:, :2])
            report["thesis_homography"] = {"rms_px": float(np.sqrt(np.mean(plane_errors**2))),
                                           "max_px": float(plane_errors.max()),
                                           "note": "plane homography fitted to the same markers (ignores their height)"}
    camera.save(out)
    if json_output:
        print_json(report)
        return
    rows = []
    if "intrinsics" in report:
        r = report["intrinsics"]
        rows.append([f"intrinsics ({r['board']})", f"{r['used']}/{r['images']} boards", f"{r['rms_px']:.3f}",
                     f"{r['worst_view_px']:.3f}"])
    if "pose" in report:
        r = report["pose"]
        rows.append(["pose (solvePnP)", f"{r['markers']} markers", f"{r['rms_px']:.3f}", f"{r['max_px']:.3f}"])
    if "thesis_homography" in report:
        r = report["thesis_homography"]
        rows.append(["plane homography", "same markers", f"{r['rms_px']:.3f}", f"{r['max_px']:.3f}"])
    _table("Reprojection error", [["step", "data", "rms px", "max px"], *rows])
    console.print(f"wrote {out}")


@vision_app.command("charuco-board")
def charuco_board_command(
    out: Path = typer.Option(..., "--out", help="Image file to write (PNG), for printing."),
    squares: str = typer.Option("7x5", "--squares", help="Squares COLUMNSxROWS."),
    square: float = typer.Option(0.03, "--square", callback=checked("board-square"),
                                 help="Square size (m) when printed at --dpi."),
    marker: float | None = typer.Option(None, "--marker", callback=checked("board-marker"),
                                        help="Marker size (m); default 0.75 of the square."),
    dictionary: str = typer.Option("DICT_5X5_100", "--dictionary", help="ArUco dictionary (OpenCV name)."),
    dpi: float = typer.Option(300.0, "--dpi", callback=checked("dpi"),
                              help="Print resolution (dots per inch)."),
) -> None:
    """Write a printable ChArUco board for `vision calibrate --board charuco` (check the printed square size)."""
    import cv2

    from magman.vision.calibration import CharucoSpec

    spec = CharucoSpec(_grid(squares, "squares", "squares", 3), square,
                       0.75 * square if marker is None else marker, dictionary)
    texels = max(20, round(square / 0.0254 * dpi))
    image, margin = spec.texture(texels)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), image):
        raise MagmanError(f"{out}: could not write the image (unknown extension?)")
    console.print(f"wrote {out}: {image.shape[1]}x{image.shape[0]} px, {texels} px per {square * 1e3:g} mm square "
                  f"at {dpi:g} dpi, margin {margin * 1e3:.1f} mm")


@vision_app.command("render")
def render_command(
    out: Path = typer.Option(..., "--out", help="Folder for frame_NNNN.png and truth.json."),
    count: int = typer.Option(10, "--count", callback=checked("frames"),
                               help="Number of frames."),
    balls: int = typer.Option(1, "--balls", callback=checked("rendered-balls"),
                               help="Balls per frame (colours blue, red, green, yellow)."),
    preset: str = typer.Option("filip2015", "--preset", help="Platform preset or TOML."),
    camera_file: Path | None = typer.Option(None, "--camera", help="Camera TOML (default: the preset's camera)."),
    speed: float = typer.Option(0.0, "--speed", callback=checked("speed"),
                                help="Ball speed (m/s) in a random direction, for motion blur."),
    noise: float = typer.Option(1.5, "--noise", callback=checked("pixel-noise"),
                                help="Sensor noise (8-bit units)."),
    seed: int = typer.Option(0, "--seed", callback=checked("seed"), help="Seed of positions and noise."),
    json_output: bool = typer.Option(False, "--json", help="Print a JSON summary."),
) -> None:
    """Write synthetic frames of balls on the surface, with exact ground truth (pixel and world centres)."""
    import cv2

    from magman.geometry import centre_profile
    from magman.vision import Renderer

    platform, camera = _platform_and_camera(preset, camera_file)
    profile = centre_profile(platform.surface, platform.ball.radius)
    renderer = Renderer(camera, platform.surface, platform.ball.radius, noise=noise, seed=seed)
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    truth = []
    for index in range(count):
        positions = _random_positions(rng, profile, balls, 2.05 * platform.ball.radius)
        centres = profile.point_xy(positions)
        angle = rng.uniform(0, 2 * np.pi, balls)
        velocities = np.column_stack([speed * np.cos(angle), speed * np.sin(angle), np.zeros(balls)])
        frame = renderer.render(centres, velocities=velocities, t=index / camera.rate)
        name = f"frame_{index:04d}.png"
        cv2.imwrite(str(out / name), frame.image)
        truth.append({"image": name, **frame.truth()})
    (out / "truth.json").write_text(json.dumps({"camera": camera.to_dict(), "ball_radius": platform.ball.radius,
                                                "frames": truth}, indent=1))
    camera.save(out / "camera.toml")
    summary = {"out": str(out), "frames": count, "balls": balls, "truth": str(out / "truth.json"),
               "camera": str(out / "camera.toml")}
    if json_output:
        print_json(summary)
    else:
        console.print(f"wrote {count} frames, truth.json and camera.toml to {out}")


def _random_positions(rng, profile, count: int, spacing: float, reach: float = 0.92) -> np.ndarray:
    """Uniform positions on the disc rho < reach rho_max with centres at least ``spacing`` apart."""
    positions: list[np.ndarray] = []
    while len(positions) < count:
        rho = profile.rho_max * reach * np.sqrt(rng.uniform())
        phi = rng.uniform(0, 2 * np.pi)
        p = np.array([rho * np.cos(phi), rho * np.sin(phi)])
        if all(np.linalg.norm(p - q) >= spacing for q in positions):
            positions.append(p)
    return np.array(positions).reshape(-1, 2)


@vision_app.command("evaluate")
def evaluate_command(
    frames_dir: Path | None = typer.Argument(None,
                                             help="Folder with frames (+ truth.json from `vision render`); default: "
                                                  "render 20 frames."),
    reference: str = typer.Option("auto", "--reference",
                                  help="truth (rendered ground truth), hough (cv2.HoughCircles annotation) "
                                       "or auto."),
    detector: str = typer.Option("tracker", "--detector", help="tracker or thesis."),
    thresholds: str = typer.Option("default", "--thresholds", help="Colour threshold preset (default, permissive, "
                                   "strict) or a colors.toml."),
    pick: bool = typer.Option(False, "--pick-thresholds",
                              help="Also choose the thesis detector's saturation/value thresholds per colour."),
    preset: str = typer.Option("filip2015", "--preset", help="Platform preset (ball radius, default camera)."),
    camera_file: Path | None = typer.Option(None, "--camera",
                                            help="Camera TOML (default: the folder's camera.toml, else the preset's)."),
    count: int = typer.Option(20, "--count", callback=checked("frames"),
                               help="Frames to render when no folder is given."),
    balls: int = typer.Option(2, "--balls", callback=checked("evaluated-balls"),
                               help="Balls per rendered frame when no folder is given."),
    seed: int = typer.Option(0, "--seed", callback=checked("seed")),
    json_output: bool = typer.Option(False, "--json", help="Print the statistics as JSON."),
) -> None:
    """Error statistics (px) of a detector and threshold set against ground truth or the Hough annotator."""
    from magman.vision import BallTracker, CameraModel, Renderer
    from magman.vision.annotate import error_statistics, hough_annotate, pick_thresholds
    from magman.vision.colors import color_classes
    from magman.vision.detection import thesis_detect

    platform = config.load(preset)
    truth_pixels: list[np.ndarray] | None = None
    truth_colors: list[list[str]] = []
    if frames_dir is None:
        from magman.geometry import centre_profile

        camera = CameraModel.load(camera_file) if camera_file else CameraModel.from_config(platform.camera)
        profile = centre_profile(platform.surface, platform.ball.radius)
        renderer = Renderer(camera, platform.surface, platform.ball.radius, seed=seed)
        rng = np.random.default_rng(seed)
        images, truth_pixels = [], []
        for _ in range(count):
            frame = renderer.render(
                profile.point_xy(_random_positions(rng, profile, balls, 2.05 * platform.ball.radius)))
            images.append(frame.image)
            truth_pixels.append(frame.pixels)
            truth_colors.append(frame.colors)
    else:
        from magman.vision.sources import ImageFolderSource

        folder_camera = frames_dir / "camera.toml"
        camera_path = camera_file or (folder_camera if folder_camera.is_file() else None)
        camera = CameraModel.load(camera_path) if camera_path else CameraModel.from_config(platform.camera)
        truth_file = frames_dir / "truth.json"
        if truth_file.is_file():
            data = json.loads(truth_file.read_text())
            names = [f["image"] for f in data["frames"]]
            images = [_read_image(frames_dir / n) for n in names]
            truth_pixels = [np.array([[b["u"], b["v"]] for b in f["balls"]]).reshape(-1, 2) for f in data["frames"]]
            truth_colors = [[b["color"] for b in f["balls"]] for f in data["frames"]]
        else:
            images = [f.image for f in ImageFolderSource(frames_dir)]
        if not images:
            raise MagmanError(f"{frames_dir}: no frames")
    mode = reference if reference != "auto" else ("truth" if truth_pixels is not None else "hough")
    if mode == "truth" and truth_pixels is None:
        raise MagmanError(f"--reference truth: {frames_dir}/truth.json is missing")
    if mode not in ("truth", "hough"):
        raise MagmanError(f"reference = {reference!r}: must be truth, hough or auto")
    pixel_radius = float(camera.sphere_pixel_radius(np.zeros(3), platform.ball.radius))
    hough_start = time.perf_counter()
    annotations = [hough_annotate(image, (0.8 * pixel_radius, 1.2 * pixel_radius))[:, :2] for image in images]
    hough_time = (time.perf_counter() - hough_start) / len(images)
    references = truth_pixels if mode == "truth" else annotations
    names = ["blue", "red", "green", "yellow"]
    if detector == "tracker":
        tracker = BallTracker([n for n in names for _ in range(2)], expected_radius=pixel_radius, preset=thresholds)
        tracker.detect(images[0])  # compile / load the kernels before timing
        start = time.perf_counter()
        found = [[(d.u, d.v) for d in tracker.detect(image)] for image in images]
    elif detector == "thesis":
        start = time.perf_counter()
        found = [[(d.u, d.v) for d in thesis_detect(image, names, pixel_radius, preset=thresholds)] for image in images]
    else:
        raise MagmanError(f"detector = {detector!r}: must be tracker or thesis")
    detector_time = (time.perf_counter() - start) / len(images)
    stats, _ = error_statistics(found, references, max_distance=pixel_radius)
    report = {"frames": len(images), "reference": mode, "detector": detector, "thresholds": thresholds,
              "detector_ms_per_frame": detector_time * 1e3, "statistics_px": stats.as_dict()}
    if mode == "truth":
        hough_stats, _ = error_statistics(annotations, references, max_distance=pixel_radius)
        report["hough_vs_truth_px"] = hough_stats.as_dict()
        report["hough_ms_per_frame"] = hough_time * 1e3
    if pick:
        picked = {}
        for cls in color_classes(None, thresholds):
            own = [np.array([p for p, c in zip(ref, cols) if c == cls.name]).reshape(-1, 2)
                   for ref, cols in zip(references, truth_colors)] \
                if truth_colors else references
            best, _ = pick_thresholds(images, own, cls, pixel_radius)
            picked[cls.name] = {"saturation_min": best.saturation_min, "value_min": best.value_min}
        report["picked_thresholds"] = picked
    if json_output:
        print_json(report)
        return
    s = report["statistics_px"]
    rows = [[f"{detector} vs {mode}", f"{s['matched']}/{s['references']}", str(s["false_positives"]),
             f"{s['mean_abs']:.4f}", f"{s['rms']:.4f}", f"{s['max']:.4f}", f"{report['detector_ms_per_frame']:.2f}"]]
    if "hough_vs_truth_px" in report:
        h = report["hough_vs_truth_px"]
        rows.append(["HoughCircles vs truth", f"{h['matched']}/{h['references']}", str(h["false_positives"]),
                     f"{h['mean_abs']:.4f}", f"{h['rms']:.4f}", f"{h['max']:.4f}",
                     f"{report['hough_ms_per_frame']:.2f}"])
    _table("Detection error (px)", [["detector", "found", "false +", "mean", "rms", "max", "ms/frame"], *rows])
    if pick:
        console.print(f"picked thresholds: {report['picked_thresholds']}")


@figures_app.command("thesis-ch4")
def thesis_ch4(
    out: Path = typer.Option(..., "--out", help="Folder for the PNG files and their captions."),
    preset: str = typer.Option("filip2015", "--preset", help="Preset name or platform TOML file."),
    json_output: bool = typer.Option(False, "--json", help="Print the written files as JSON."),
) -> None:
    """Thesis Figs. 4.1 (homography error on the rim), 4.2 (correction), 4.4 (annotation errors), exact ray cast."""
    from magman.viz.vision_figures import write_thesis_ch4

    from magman.viz.thesis_results import write_ch4

    from .progress import progress_bar

    platform = config.load(preset)
    with progress_bar("thesis chapter 4 figures") as report:
        written = write_thesis_ch4(platform, out, progress=report) + write_ch4(platform, out)
    print_written(written, json_output)
