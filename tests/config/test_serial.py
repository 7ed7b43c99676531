"""The coil count a serial board protocol can carry, checked before a serial run starts."""

import numpy as np
import pytest

from magman import config
from magman.errors import ConfigError
from magman.runtime.protocol import MagmanProtocol

BOWL = config.load("filip2015")


def test_the_limit_is_the_protocols_frame_limit():
    # The magman-v1 command frame carries MAX_COILS set-points and refuses one more.
    protocol = MagmanProtocol()
    limit = protocol.MAX_COILS
    frame = protocol.encode_command(1, np.zeros(limit))
    assert len(frame) == 2 + 4 + 2 * limit + 2
    assert protocol.command_receiver().feed(frame), "the device side accepts a full frame"
    with pytest.raises(ValueError):
        protocol.encode_command(1, np.zeros(limit + 1))


def test_presets_and_a_full_frame_pass():
    for name in config.preset_names():
        config.check_serial_coil_count(config.load(name), MagmanProtocol.MAX_COILS)
    eight = config.replace(BOWL, coils={"rows": 8, "columns": 8, "pitch": 0.012})
    config.check_serial_coil_count(eight, MagmanProtocol.MAX_COILS)


def test_more_coils_than_a_frame_carries_are_refused_in_one_line():
    nine = config.replace(BOWL, coils={"rows": 9, "columns": 8, "pitch": 0.012})  # a valid simulated platform
    with pytest.raises(ConfigError) as info:
        config.check_serial_coil_count(nine, MagmanProtocol.MAX_COILS)
    message = str(info.value)
    assert message.startswith("coils.rows x coils.columns = 9 x 8: 72 coils, more than the serial board protocol "
                              "carries in one frame (at most 64)")
    assert "\n" not in message
