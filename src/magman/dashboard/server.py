"""The dashboard's web server: FastAPI on uvicorn, the page's files, one WebSocket per page.

It runs in a process of its own (:mod:`magman.dashboard.process`), never in the loop's: it reads the
loop's snapshots from the shared ring and sends the page's requests to the loop's process through the
link (:class:`~magman.dashboard.link.LoopClient`); "all coils off" it sets itself, in the ring's coil
switch. A replay and the calibration wizard run here too (they do not touch any loop).

Protocol (JSON text messages; every quantity in SI units, NaN sent as null):

server -> page
    ``hello``    {client, mode: live|run|replay, geometry, choices, token_required}
    ``state``    {items: [snapshot, ...], missed}: the loop's snapshots since the last batch, encoded once
                 for all pages and sent at :data:`SEND_RATE` batches per second (each snapshot: t, est,
                 meas, plant, ref, u, force, alloc, innovation, lateness, coils_off, tripped, replay)
    ``control``  {owner, you, watchers}: who holds control (one page at a time)
    ``session``  {running, task, choice, ended: {cause, message} | null, paths and gains (per ball), folder, ...}
    ``error``    {message}: a refused request, in words
page -> server
    ``claim`` {token?}, ``release``
    ``command`` {name, ...}: start {task, preset, plant}, stop, reset, all_off, coils_on, target {x, y, ball},
                 path {points, speed, ball}, oscillate {speed | amplitude, angle_deg, ball}, gains {kp, ki, kd, ball},
                 play, pause, speed {value}, seek {t}

Every command needs control. Bound to 127.0.0.1 any page may take control when it is free; on any
other host control needs the token the command printed at start (HTTP posts send it as
``X-Magman-Token``). The loop never waits for a page: it writes into the ring, one broadcaster task
reads from there for all pages, and each page's sender task only sends what the broadcaster queued.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import secrets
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
#: Longest wait (s) for the loop's process to start a run (a cold numba cache compiles first) or to take
#: any other request.
START_TIMEOUT = 900.0
COMMAND_TIMEOUT = 10.0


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
    """What the pages share: the state source, who holds control, the session, the camera view, the wizard.

    ``mode``: ``live`` (runs started from the page, :class:`~magman.dashboard.live.LiveHost` in the loop's
    process), ``run`` (a ``magman run`` loop, :class:`~magman.dashboard.live.RunHost`), ``replay`` (a logged
    run played here, :meth:`open_replay`). ``loop``: the :class:`~magman.dashboard.link.LoopClient` of the
    loop's process (None for a replay); its ring is the state source, else this hub's own
    :class:`~magman.dashboard.buffer.StateBuffer`.
    """

    def __init__(self, *, mode: str = "live", preset: str = "filip2015", platform: Any = None,
                 host: str = "127.0.0.1", calibration_out: Path | None = None, token: str | None = None,
                 loop: Any = None, buffer_capacity: int = 512):
        from magman import config

        self.mode = mode
        self.preset = preset
        self.platform = platform if platform is not None else config.load(preset)
        self.loop = loop
        self.source: Any = loop.ring if loop is not None and loop.ring is not None else StateBuffer(buffer_capacity)
        """Where the snapshots come from: ``since(sequence, limit)``, ``last_sequence``, ``latest()``."""
        self.keeper = None if loop is None else loop.frames
        """The real camera's newest image (a :class:`~magman.dashboard.shared.FrameSlot`), or None."""
        self.token = token if token is not None else (None if host in LOOPBACK_HOSTS else secrets.token_urlsafe(12))
        self.clients: dict[int, Client] = {}
        self.owner: int | None = None
        self.version = 0
        """Bumped whenever control or the session changes: each page's sender then sends both."""
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._frames_lock = threading.Lock()
        self.playback: Any = None
        self.replay_name = self._replay_task = ""
        self.starting = False
        self.calibration_out = Path(calibration_out) if calibration_out is not None else Path("calibration")
        self._view: Any = None
        self._wizard: Any = None
        self._worker: Any = None
        self.host = host
        self.socket_url: str | None = None
        """ws:// address of this hub's server (set once it listens; the frame process follows it)."""
        self.queues: dict[int, asyncio.Queue] = {}
        """Each page's outgoing state batches (filled by one broadcaster task)."""
        self.broadcaster: asyncio.Task | None = None
        if loop is not None:
            loop.on_session = self.session_changed
            if loop.session:
                self.session_changed(loop.session)

    # -- sources ------------------------------------------------------------------------------------------
    @property
    def session(self) -> dict[str, Any]:
        """The loop host's newest description of its session (empty until it sent one)."""
        return {} if self.loop is None else self.loop.session

    @property
    def task(self) -> str:
        return str(self.session.get("task", "")) if self.mode != "replay" else self._replay_task

    def session_changed(self, session: dict[str, Any]) -> None:
        """The loop's host described its session anew (from the link's reader thread)."""
        platform = session.get("platform")
        if platform is not None and platform is not self.platform:
            from magman import config

            if config.to_toml(platform) != config.to_toml(self.platform):
                self.platform, self._view = platform, None
                threading.Thread(target=self.start_frames, name="magman-frames-start", daemon=True).start()
        self.bump()

    def open_replay(self, run: Any) -> None:
        from .replay_source import Playback, ReplaySource

        self.mode = "replay"
        self.platform = run.platform
        self._replay_task = str(run.meta.get("scenario", ""))
        self.replay_name = run.folder.name
        self.playback = Playback(ReplaySource(run), self.source).start()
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
        """(Re)start the frame process for the present platform (needs :attr:`socket_url`).

        Not for a real camera (:attr:`keeper`): those frames come from the loop's process.
        """
        from .frames import RenderWorker

        with self._frames_lock:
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
        return self.source.latest()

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
    def session_message(self) -> dict:
        message: dict[str, Any] = {"type": "session", "mode": self.mode, "task": self.task, "starting": self.starting,
                                   "running": False, "ended": None, "paths": None, "gains": None}
        if self.mode == "replay":
            message.update(replay=self.playback.status(), run=self.replay_name)
        else:
            if self.mode == "live":
                message.update(choice=None, folder=None)
            message.update({k: v for k, v in self.session.items() if k != "platform"})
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
        if self.loop is None:
            raise MagmanError(f"{name}: no loop to steer")
        if name in ("all_off", "coils_on"):
            if not self.session.get("running"):
                raise MagmanError(f"{name}: no run is going: press start")
            self.loop.set_coils_off(name == "all_off")  # the gate reads it in the next tick the loop runs
        elif self.starting:
            raise MagmanError("a run is being started: wait a moment")
        elif name in ("start", "reset"):
            self.starting = True
            self.bump()
            try:
                await self.loop.request(name, args, START_TIMEOUT)
            finally:
                self.starting = False
        else:
            await self.loop.request(name, args, COMMAND_TIMEOUT)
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

    def authorize(self, token: str | None) -> None:
        """HTTP requests that change something: the token when the server is not on loopback."""
        if self.token is not None and not (token and secrets.compare_digest(str(token), self.token)):
            raise MagmanError("this needs the token printed by `magman dashboard` (header X-Magman-Token)")

    def close(self) -> None:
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
    last = hub.source.last_sequence
    period = 1.0 / SEND_RATE
    while True:
        await asyncio.sleep(period)
        items, newest, missed = hub.source.since(last, BATCH_LIMIT)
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
    """The frame process's socket: the broadcast batches only; it ends when the socket closes."""
    queue: asyncio.Queue = asyncio.Queue(maxsize=2)
    key = -id(queue)
    hub.queues[key] = queue

    async def send() -> None:
        try:
            while True:
                await websocket.send_text(await queue.get())
        except Exception:  # the frame process went away: the receive below sees it
            return

    sender = asyncio.create_task(send())
    try:
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass
    except Exception:
        pass
    finally:
        sender.cancel()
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


class AppServer:
    """uvicorn serving ``create_app(hub)`` in a thread of the server's process (``start`` returns once it
    listens; a thread, so that uvicorn leaves the process's signals alone: its parent decides when it ends)."""

    def __init__(self, hub: Hub, host: str = "127.0.0.1", port: int = 8050, *, log_level: str = "warning"):
        import uvicorn

        self.hub = hub
        self.host, self.port = host, int(port)
        config = uvicorn.Config(create_app(hub), host=host, port=self.port, log_level=log_level,
                                ws_ping_interval=5.0, ws_ping_timeout=10.0, lifespan="off",
                                timeout_graceful_shutdown=1.0)
        self.server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None

    def start(self, timeout: float = 20.0) -> AppServer:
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
        self.hub.close()  # the frame process first: its socket would hold uvicorn's graceful shutdown
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(5.0)


def free_port(host: str = "127.0.0.1") -> int:
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
