"""Shared pieces of the study tests: tiny specs (episodes of a fraction of a second)."""

from __future__ import annotations

import pytest

TINY = """
name = "tiny"
scenario = "oscillate-natural"
duration = 0.4
seeds = {seeds}
entropy = 11

[grid.plant]
mass_scale = [0.9, 1.1]

[distributions.plant]
latency = {{uniform = [0.027, 0.04]}}

[[criteria]]
metric = "escaped"
equals = false
[[criteria]]
metric = "cross_rms"
max = 0.002
"""


def tiny_text(seeds: int = 3) -> str:
    return TINY.format(seeds=seeds)


@pytest.fixture
def tiny_spec():
    from magman.studies import parse_spec
    import tomllib

    text = tiny_text()
    return parse_spec(tomllib.loads(text)), text
