"""The dashboard's frame process: renders the simulated camera image and serves it on its own port.

Started by :class:`magman.dashboard.frames.RenderWorker`; prints ``port N`` once it listens. It follows
the dashboard's WebSocket (``?role=frames``) for the newest snapshot, reconnecting when the server
restarts, and ends when its parent process is gone.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


def follow(url: str, latest: dict) -> None:
    """Keep ``latest["state"]`` the newest snapshot of the dashboard at ``url``."""
    import websockets.sync.client as client

    while True:
        try:
            with client.connect(url, max_size=None) as connection:
                while True:
                    message = json.loads(connection.recv())
                    if message.get("type") == "state" and message.get("items"):
                        latest["state"] = message["items"][-1]
        except Exception:
            time.sleep(0.5)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--platform", required=True)
    parser.add_argument("--socket", required=True)
    parser.add_argument("--host", default="127.0.0.1")
    args = parser.parse_args()
    try:  # pictures for people wait; the control loop's process must not
        os.nice(10)
    except OSError:
        pass
    from magman import config

    from .frames import CameraView

    view = CameraView(config.load(args.platform))
    view.encoded(None)  # the renderer's background and first-call costs, before any page asks
    latest: dict = {"state": None}
    threading.Thread(target=follow, args=(args.socket, latest), daemon=True).start()

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (the http.server name)
            if not self.path.startswith("/frame.jpg"):
                self.send_error(404)
                return
            data = view.jpeg(latest["state"])
            self.send_response(200)
            self.send_header("Content-Type", "image/jpeg")
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("Access-Control-Allow-Origin", "*")
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer((args.host, 0), Handler)
    server.daemon_threads = True
    try:
        print(f"port {server.server_address[1]}", flush=True)
    except BrokenPipeError:  # the server's process ended while this one started
        return
    parent = os.getppid()

    def watch_parent() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        server.shutdown()

    threading.Thread(target=watch_parent, daemon=True).start()
    server.serve_forever()


if __name__ == "__main__":
    main()
