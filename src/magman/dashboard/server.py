"""The dashboard's web server: FastAPI on uvicorn, the page's files, one WebSocket per page.

Protocol (JSON text messages; every quantity in SI units, NaN sent as null):

server -> page
    ``hello``    {client, mode: live|run|replay, geometry, choices, token_required}
    ``state``    {items: [snapshot, ...], missed}: the loop's snapshots since the last batch, encoded once
                 for all pages and sent at :data:`SEND_RATE` batches per second (each snapshot: t, est,
                 meas, plant, ref, u, force, alloc, innovation, lateness, coils_off, tripped, replay)
    ``control``  {owner, you, watchers}: who holds control (one page at a time)
    ``session``  {running, task, preset, plant, ended: {cause, message} | null, path, gains, folder, ...}
    ``error``    {message}: a refused request, in words
page -> server
    ``claim`` {token?}, ``release``
    ``command`` {name, ...}: start {task, preset, plant}, stop, reset, all_off, coils_on, target {x, y},
                 path {points, speed}, oscillate {speed | amplitude, angle_deg}, gains {kp, ki, kd},
                 play, pause, speed {value}, seek {t}

Every command needs control. Bound to 127.0.0.1 any page may take control when it is free; on any
other host control needs the token the command printed at start (HTTP posts send it as
``X-Magman-Token``). The loop never waits for a page: it publishes into the hub's
:class:`~magman.dashboard.buffer.StateBuffer` and each page's sender task reads from there.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import secrets
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Header, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from magman.errors import MagmanError

from .buffer import StateBuffer

#: State batches per second sent to each page.
SEND_RATE = 25.0
#: Most snapshots in one batch (a page that fell further behind skips the older ones).
BATCH_LIMIT = 64
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
#: Interpreter switch interval while serving (s; Python's default 5 ms): how long the loop thread may wait
#: for the interpreter lock while the server thread runs Python.
SWITCH_INTERVAL = 0.0001


def sanitize(value: Any) -> Any:
    """NaN and infinities become None (JSON has no NaN), containers are walked."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: sanitize(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [sanitize(v) for v in value]
    if hasattr(value, "tolist"):
        return sanitize(value.tolist())
    return value


@dataclass
class Client:
    id: int
    address: str
    since: float = field(default_factory=time.time)


class Hub:
    """What the pages share: the state source, the buffer, who holds control, the camera view, the wizard.

    ``mode``: ``live`` (runs started from the page, :class:`~magman.dashboard.live.LiveSession`), ``run``
    (a ``magman run`` loop attached from outside, :meth:`attach_run`), ``replay`` (a logged run,
    :meth:`open_replay`).
    """

    def __init__(self, *, mode: str = "live", preset: str = "filip2015", host: str = "127.0.0.1",
                 runs: Path | None = None, calibration_out: Path | None = None, token: str | None = None,
                 buffer_capacity: int = 512):
        from magman import config

        self.mode = mode
        self.preset = preset
        self.platform = config.load(preset)
        self.buffer = StateBuffer(buffer_capacity)
        self.runs = runs
        self.token = token if token is not None else (None if host in LOOPBACK_HOSTS else secrets.token_urlsafe(12))
        self.clients: dict[int, Client] = {}
        self.owner: int | None = None
        self.version = 0
        """Bumped whenever control or the session changes: each page's sender then sends both."""
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self.session: Any = None
        self.attached: Any = None
        self.playback: Any = None
        self.starting = False
        self.task = ""
        self.choice: Any = None
        self.calibration_out = Path(calibration_out) if calibration_out is not None else Path("calibration")
        self._view: Any = None
        self._wizard: Any = None
        self._worker: Any = None
        self.keeper: Any = None
        self.host = host
        self.socket_url: str | None = None
        """ws:// address of this hub's server (set by :class:`DashboardServer`; the frame process follows it)."""
        self.queues: dict[int, asyncio.Queue] = {}
        """Each page's outgoing state batches (filled by one broadcaster task)."""
        self.broadcaster: asyncio.Task | None = None

    # -- sources ------------------------------------------------------------------------------------------
    def attach_run(self, attached: Any, platform: Any, task: str, keeper: Any = None) -> None:
        """A ``magman run`` loop (already attached with :func:`~magman.dashboard.live.attach`)."""
        self.mode, self.attached, self.platform, self.task, self.keeper = "run", attached, platform, task, keeper
        self._view = None
        self.bump()

    def open_replay(self, run: Any) -> None:
        from .replay_source import Playback, ReplaySource

        self.mode = "replay"
        self.platform = run.platform
        self.task = str(run.meta.get("scenario", ""))
        self.replay_name = run.folder.name
        self.playback = Playback(ReplaySource(run), self.buffer).start()
        self._view = None
        self.start_frames()
        self.bump()

    @property
    def view(self) -> Any:
        from .frames import CameraView

        if self._view is None:
            self._view = CameraView(self.platform, keeper=self.keeper)
        return self._view

    def start_frames(self) -> None:
        """(Re)start the frame process for the present platform (needs :attr:`socket_url`, set by the server).

        Not for a real camera (:attr:`keeper`): those frames exist only in this process.
        """
        from .frames import RenderWorker

        if self.socket_url is None or self.keeper is not None:
            return
        if self._worker is not None:
            from magman import config

            if config.to_toml(self._worker.platform) == config.to_toml(self.platform):
                return
            self._worker.close()
        self._worker = RenderWorker(self.platform, self.socket_url + "?role=frames", self.host)
        self.bump()

    @property
    def frames_port(self) -> int | None:
        return None if self._worker is None else self._worker.port

    def frame_jpeg(self) -> bytes:
        """The camera image made in this process (real frames; rendered ones when no frame process runs)."""
        return self.view.jpeg(self.latest())

    @property
    def wizard(self) -> Any:
        from .calibration import CalibrationWizard

        if self._wizard is None:
            self._wizard = CalibrationWizard(self.platform, self.calibration_out)
        return self._wizard

    def latest(self) -> dict | None:
        items, _, _ = self.buffer.since(self.buffer.last_sequence - 1)
        return items[-1] if items else None

    def bump(self) -> None:
        with self._lock:
            self.version += 1

    # -- clients and control -------------------------------------------------------------------------------
    def join(self, address: str) -> Client:
        client = Client(next(self._ids), address)
        with self._lock:
            self.clients[client.id] = client
            if self.owner is None and self.token is None:
                self.owner = client.id  # the first page on a loopback server holds control
        self.bump()
        return client

    def leave(self, client: Client) -> None:
        with self._lock:
            self.clients.pop(client.id, None)
            if self.owner == client.id:
                self.owner = None
        self.bump()

    def claim(self, client: Client, token: str | None) -> None:
        with self._lock:
            if self.token is not None and not (token and secrets.compare_digest(str(token), self.token)):
                raise MagmanError("control needs the token printed by `magman dashboard` (wrong or missing)")
            if self.owner is not None and self.owner != client.id:
                raise MagmanError(f"control is held by page #{self.owner}; it must release it first")
            self.owner = client.id
        self.bump()

    def release(self, client: Client) -> None:
        with self._lock:
            if self.owner == client.id:
                self.owner = None
        self.bump()

    def control_message(self, client: Client) -> dict:
        return {"type": "control", "owner": self.owner, "you": self.owner == client.id,
                "watchers": len(self.clients)}

    # -- what runs ----------------------------------------------------------------------------------------
    def _steering(self) -> Any:
        attached = self.session.attached if self.session is not None else self.attached
        return None if attached is None else attached.steering

    def _attached(self) -> Any:
        return self.session.attached if self.session is not None else self.attached

    def session_message(self) -> dict:
        message: dict[str, Any] = {"type": "session", "mode": self.mode, "task": self.task, "starting": self.starting}
        steering = self._steering()
        if self.mode == "live":
            session = self.session
            message.update(running=bool(session is not None and session.running),
                           ended=None if session is None else session.ended(),
                           choice=None if self.choice is None else {"task": self.choice.task,
                                                                    "preset": self.choice.preset,
                                                                    "plant": self.choice.plant},
                           folder=None if session is None or session.folder is None else str(session.folder))
        elif self.mode == "run":
            executor = self.attached.executor
            message.update(running=bool(executor.loop.running),
                           ended=None if executor.loop.running or not executor.supervisor.tripped else
                           {"cause": executor.supervisor.cause, "message": executor.supervisor.message})
        else:
            message.update(running=False, ended=None, replay=self.playback.status(), run=self.replay_name)
        message["path"] = None if steering is None or steering.path is None else steering.path.tolist()
        message["gains"] = None if steering is None else steering.current_gains()
        message["geometry"] = self.geometry()
        message["frames_port"] = self.frames_port
        return sanitize(message)

    def geometry(self) -> dict:
        from magman.geometry import centre_profile, support_profile

        platform = self.platform
        return sanitize({
            "coils": platform.coil_positions.tolist(),
            "pitch": platform.coils.pitch,
            "flat_radius": platform.surface.flat_radius,
            "outer_radius": support_profile(platform.surface).rho_max,
            "reach": centre_profile(platform.surface, platform.ball.radius).rho_max,
            "ball_radius": platform.ball.radius,
            "balls": [ball.color for ball in platform.balls],
            "control_rate": platform.rates.control,
            "camera_rate": platform.camera.rate,
            "resolution": list(platform.camera.resolution),
        })

    @staticmethod
    def choices() -> dict:
        from magman.config.loader import preset_names
        from magman.loop.plant_options import PLANT_KEYS
        from magman.loop.scenarios import SCENARIOS

        return {"presets": list(preset_names()), "tasks": [{"name": s.name, "summary": s.summary, "balls": s.ball_count,
                                                            "preset": s.preset} for s in SCENARIOS.values()],
                "plant_keys": {k: v[4] for k, v in PLANT_KEYS.items()}}

    async def command(self, client: Client, name: str, args: dict) -> None:
        """Run one command of the page holding control (MagmanError / ValueError: refused, in words)."""
        if self.owner != client.id:
            raise MagmanError("this page only watches: take control first" if self.owner is None else
                              f"this page only watches: control is held by page #{self.owner}")
        if self.mode == "replay":
            return self._replay_command(name, args)
        if name in ("start", "reset", "stop"):
            if self.mode != "live":
                if name == "stop":
                    self.attached.executor.loop.stop()
                    return
                raise MagmanError(f"{name}: this dashboard watches a `magman run`; start and reset are its own")
            return await self._session_command(name, args)
        attached = self._attached()
        if attached is None or (self.session is not None and not self.session.running):
            raise MagmanError(f"{name}: no run is going: press start")
        if name == "all_off":
            attached.gate.off = True  # the gate zeroes the coils in the next tick the loop runs
        elif name == "coils_on":
            attached.gate.off = False
        else:
            steering = attached.steering
            if steering is None:
                raise MagmanError(f"{name}: this task drives several balls; targets, paths and gains are for one")
            if name == "target":
                change = steering.target(float(args["x"]), float(args["y"]))
            elif name == "path":
                change = steering.follow(args["points"], float(args.get("speed", 0.05)))
            elif name == "oscillate":
                amplitude = args.get("amplitude")
                change = steering.oscillate(speed=None if args.get("speed") is None else float(args["speed"]),
                                            amplitude=None if amplitude is None else float(amplitude),
                                            angle_deg=float(args.get("angle_deg", 0.0)))
            elif name == "gains":
                change = steering.gains(float(args["kp"]), float(args["ki"]), float(args["kd"]))
            else:
                raise MagmanError(f"unknown command {name!r}")
            attached.tap.submit(change)
            await asyncio.sleep(0.05)  # the loop applies it within a tick; the session message shows it
        self.bump()

    def _replay_command(self, name: str, args: dict) -> None:
        playback = self.playback
        if name == "play":
            playback.play(True)
        elif name == "pause":
            playback.play(False)
        elif name == "speed":
            playback.set_speed(float(args["value"]))
        elif name == "seek":
            playback.seek(float(args["t"]))
        else:
            raise MagmanError(f"{name}: not available in a replay (play, pause, speed, seek)")
        self.bump()

    async def _session_command(self, name: str, args: dict) -> None:
        from .live import LiveSession, SessionChoice

        if self.starting:
            raise MagmanError("a run is being started: wait a moment")
        if name == "stop" or self.session is not None:
            session = self.session
            if session is not None:
                await asyncio.to_thread(session.stop)
            if name == "stop":
                self.bump()
                return
        if name == "start":
            plant = {str(k): v for k, v in (args.get("plant") or {}).items() if v not in (None, "")}
            choice = SessionChoice(task=str(args.get("task") or "regulate"), preset=args.get("preset") or None,
                                   plant=plant, seed=int(args.get("seed", 0)))
        else:
            if self.choice is None:
                raise MagmanError("reset: nothing was started yet")
            choice = SessionChoice(self.choice.task, self.choice.preset, self.choice.plant, self.choice.seed + 1)
        session = LiveSession(choice, self.buffer, runs=self.runs)  # validates task, preset and plant keys
        self.choice, self.task, self.starting = choice, choice.task, True
        self.session = None
        self.bump()
        try:
            await asyncio.to_thread(session.start)
            self.session = session
            self.platform = session.platform  # the task's (ball count, rates): the geometry the page draws
            self._view = None
            await asyncio.to_thread(self.start_frames)
        finally:
            self.starting = False
            self.bump()

    def authorize(self, token: str | None) -> None:
        """HTTP requests that change something: the token when the server is not on loopback."""
        if self.token is not None and not (token and secrets.compare_digest(str(token), self.token)):
            raise MagmanError("this needs the token printed by `magman dashboard` (header X-Magman-Token)")

    def close(self) -> None:
        if self.session is not None:
            self.session.stop()
        if self.playback is not None:
            self.playback.close()
        if self._worker is not None:
            self._worker.close()


def static_dir() -> Path:
    return Path(str(resources.files("magman.dashboard") / "static"))


def create_app(hub: Hub):
    """The FastAPI application of ``hub``."""
    app = FastAPI(title="magman dashboard", docs_url=None, redoc_url=None)
    app.state.hub = hub
    app.mount("/static", StaticFiles(directory=static_dir()), name="static")

    @app.exception_handler(MagmanError)
    async def refused(request: Request, error: MagmanError):
        return JSONResponse({"error": str(error)}, status_code=400)

    @app.get("/")
    def index():
        return FileResponse(static_dir() / "index.html", media_type="text/html")

    @app.get("/favicon.ico")
    def favicon():
        return Response(status_code=204)

    @app.get("/api/info")
    def info():
        return {"mode": hub.mode, "geometry": hub.geometry(), "choices": hub.choices(),
                "token_required": hub.token is not None}

    @app.get("/api/frame.jpg")
    def frame():
        return Response(hub.frame_jpeg(), media_type="image/jpeg",
                        headers={"Cache-Control": "no-store"})

    # -- calibration ------------------------------------------------------------------------------------
    @app.get("/api/calibration/points")
    def calibration_points():
        return {"points": hub.wizard.known_points(), "resolution": list(hub.wizard.camera.resolution)}

    @app.post("/api/calibration/capture")
    def calibration_capture(x_magman_token: str | None = Header(None)):
        hub.authorize(x_magman_token)
        view = hub.view
        image = view.raw(hub.latest())
        hub.wizard.capture(image)
        import cv2

        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        return Response(encoded.tobytes(), media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    @app.post("/api/calibration/intrinsics")
    async def calibration_intrinsics(request: Request, x_magman_token: str | None = Header(None)):
        hub.authorize(x_magman_token)
        body = await request.json()
        report = await asyncio.to_thread(
            hub.wizard.intrinsics, body.get("images") or [], board=str(body.get("board", "chessboard")),
            pattern=str(body.get("pattern", "9x6")), squares=str(body.get("squares", "7x5")),
            square=float(body.get("square", 0.02)))
        return sanitize(report)

    @app.post("/api/calibration/pose")
    async def calibration_pose(request: Request, x_magman_token: str | None = Header(None)):
        hub.authorize(x_magman_token)
        body = await request.json()
        return sanitize(hub.wizard.pose(list(body.get("clicks") or [])))

    @app.post("/api/calibration/mask")
    async def calibration_mask(request: Request, x_magman_token: str | None = Header(None)):
        hub.authorize(x_magman_token)
        body = await request.json()
        png, share = hub.wizard.mask(str(body.get("color", "blue")), float(body["hue_low"]), float(body["hue_high"]),
                                     float(body["saturation_min"]), float(body["value_min"]))
        return Response(png, media_type="image/png", headers={"X-Mask-Share": f"{share:.6f}",
                                                               "Cache-Control": "no-store"})

    @app.post("/api/calibration/save")
    def calibration_save(x_magman_token: str | None = Header(None)):
        hub.authorize(x_magman_token)
        return hub.wizard.save()

    # -- the live socket --------------------------------------------------------------------------------
    @app.websocket("/ws")
    async def socket(websocket: WebSocket):
        await websocket.accept()
        if hub.broadcaster is None or hub.broadcaster.done():
            hub.broadcaster = asyncio.create_task(_broadcast(hub))
        if websocket.query_params.get("role") == "frames":  # the frame process: state only, no control
            return await _follow_only(websocket, hub)
        client = hub.join(websocket.client.host if websocket.client else "?")
        await websocket.send_json({"type": "hello", "client": client.id, "mode": hub.mode,
                                   "geometry": hub.geometry(), "choices": hub.choices(),
                                   "token_required": hub.token is not None})
        queue: asyncio.Queue = asyncio.Queue(maxsize=8)
        hub.queues[client.id] = queue
        sender = asyncio.create_task(_send_state(websocket, hub, client, queue))
        try:
            while True:
                message = await websocket.receive_json()
                kind = message.get("type")
                try:
                    if kind == "claim":
                        hub.claim(client, message.get("token"))
                    elif kind == "release":
                        hub.release(client)
                    elif kind == "command":
                        args = {k: v for k, v in message.items() if k not in ("type", "name")}
                        await hub.command(client, str(message.get("name")), args)
                    elif kind == "ping":
                        await websocket.send_json({"type": "pong", "t": message.get("t")})
                    else:
                        raise MagmanError(f"unknown message type {kind!r}")
                except (MagmanError, ValueError, KeyError, TypeError) as error:
                    text = f"missing {error}" if isinstance(error, KeyError) else str(error)
                    await websocket.send_json({"type": "error", "message": text})
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            sender.cancel()
            hub.queues.pop(client.id, None)
            hub.leave(client)

    return app


async def _broadcast(hub: Hub) -> None:
    """Every 1/SEND_RATE s: the new snapshots, encoded once, queued for every page.

    A page whose queue is full (it stalls) loses its oldest batch; nobody waits for it.
    """
    last = hub.buffer.last_sequence
    period = 1.0 / SEND_RATE
    while True:
        await asyncio.sleep(period)
        items, newest, missed = hub.buffer.since(last, BATCH_LIMIT)
        if not items:
            continue
        last = newest
        if not hub.queues:
            continue
        text = json.dumps({"type": "state", "items": sanitize(items), "missed": missed}, separators=(",", ":"))
        for queue in list(hub.queues.values()):
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(text)


async def _follow_only(websocket: Any, hub: Hub) -> None:
    queue: asyncio.Queue = asyncio.Queue(maxsize=2)
    key = -id(queue)
    hub.queues[key] = queue
    try:
        while True:
            await websocket.send_text(await queue.get())
    except Exception:
        return
    finally:
        hub.queues.pop(key, None)


async def _send_state(websocket: Any, hub: Hub, client: Client, queue: asyncio.Queue) -> None:
    """This page's sender: the broadcast batches, and control and session whenever they change."""
    seen_version = -1
    latest = hub.latest()
    try:
        if latest is not None:  # a new page draws the present state at once
            await websocket.send_json({"type": "state", "items": [sanitize(latest)], "missed": 0})
        while True:
            try:
                text = await asyncio.wait_for(queue.get(), 0.2)
            except asyncio.TimeoutError:
                text = None
            if hub.version != seen_version:
                seen_version = hub.version
                await websocket.send_json(hub.control_message(client))
                await websocket.send_json(hub.session_message())
            if text is not None:
                await websocket.send_text(text)
    except Exception:  # the page went away: its receive loop ends the connection
        return


class DashboardServer:
    """uvicorn serving ``create_app(hub)`` in a background thread (``start`` returns once it listens)."""

    def __init__(self, hub: Hub, host: str = "127.0.0.1", port: int = 8050, *, log_level: str = "warning"):
        import uvicorn

        self.hub = hub
        self.host, self.port = host, int(port)
        config = uvicorn.Config(create_app(hub), host=host, port=self.port, log_level=log_level,
                                ws_ping_interval=5.0, ws_ping_timeout=10.0, lifespan="off")
        self.server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}/"

    def start(self, timeout: float = 20.0) -> DashboardServer:
        # The loop thread must get the interpreter back quickly from the server's thread.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL)
        self._thread = threading.Thread(target=self.server.run, name="magman-dashboard", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise MagmanError(f"dashboard: could not serve on {self.host}:{self.port} (port in use?)")
            time.sleep(0.02)
        local = "127.0.0.1" if self.host in ("0.0.0.0", "::", "localhost") else self.host
        self.hub.socket_url = f"ws://{local}:{self.port}/ws"
        self.hub.start_frames()
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(5.0)
        self.hub.close()
        sys.setswitchinterval(getattr(self, "_switch_interval", sys.getswitchinterval()))


def free_port(host: str = "127.0.0.1") -> int:
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
