"""The live dashboard in the browser: watch, steer and calibrate the platform, and replay logged runs.

``server``         FastAPI app on uvicorn: the page, the WebSocket protocol, control ownership, token
``buffer``         the bounded drop-oldest buffer the loop publishes into (the loop never waits)
``tap``            the loop-side blocks: ``CoilGate`` (all coils off) and ``DashboardTap`` (snapshots, commands)
``live``           ``attach`` (a wall-clock loop gains the blocks) and ``LiveSession`` (a run started from the page)
``steering``       targets, drawn paths, oscillations and gains as controllers of the control layer
``replay_source``  a logged run as snapshots at any time, played at a chosen speed
``frames``         the camera image for the page (rendered or real) with detections and estimates drawn
``calibration``    the calibration wizard: intrinsics, pose from clicked points, colour thresholds, files
``static/``        the page itself (plain HTML, CSS and JavaScript with canvas; nothing from a CDN)
"""

from .buffer import StateBuffer
from .server import DashboardServer, Hub, create_app

__all__ = ["DashboardServer", "Hub", "StateBuffer", "create_app"]
