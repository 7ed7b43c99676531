"""The live dashboard in the browser: watch, steer and calibrate the platform, and replay logged runs.

``process``        the server in a process of its own (``DashboardServer``), started from the loop's process
``link``           the two ends between the processes: shared memory and the pipe of the page's requests
``shared``         the shared memory: the snapshot ring (with the coil switch) and the real camera's frame
``server``         FastAPI app on uvicorn (in the server's process): the page, the WebSocket protocol, control
``buffer``         the bounded drop-oldest buffer a replay publishes into (in the server's process)
``tap``            the loop-side blocks: ``CoilGate`` (all coils off) and ``DashboardTap`` (snapshots, commands)
``live``           ``attach`` (a wall-clock loop gains the blocks), the hosts that answer the page in the loop's
                   process (``RunHost``, ``LiveHost``) and ``LiveSession`` (a run started from the page)
``steering``       targets, drawn paths, oscillations and gains as controllers of the control layer
``replay_source``  a logged run as snapshots at any time, played at a chosen speed
``frames``         the camera image for the page (rendered or real) with detections and estimates drawn
``calibration``    the calibration wizard: intrinsics, pose from clicked points, colour thresholds, files
``static/``        the page itself (plain HTML, CSS and JavaScript with canvas; nothing from a CDN)
"""

from .buffer import StateBuffer
from .link import LoopLink
from .process import DashboardServer, ServerOptions
from .shared import SnapshotRing

# The web server (FastAPI, uvicorn) is imported only where it runs: ``magman.dashboard.server``.
__all__ = ["DashboardServer", "LoopLink", "ServerOptions", "SnapshotRing", "StateBuffer"]
