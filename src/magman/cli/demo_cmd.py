"""`magman demo`: the main job on the built-in simulator (replaced as the closed loop lands)."""

from __future__ import annotations

from magman import config

from .groups import app
from .output import print_table


@app.command("demo")
def demo(preset: str = "filip2015") -> None:
    """Show the platform that the demo runs on."""
    platform = config.load(preset)
    print_table(
        f"platform {platform.name}",
        [
            ("coils", f"{platform.coils.rows} x {platform.coils.columns}", ""),
            ("pitch", platform.coils.pitch, "m"),
            ("ball mass", platform.ball.mass, "kg"),
            ("rim radius", platform.surface.rim_radius_design, "m"),
        ],
    )
