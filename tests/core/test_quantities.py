"""The metric schema: display units, filled unit columns, NaN shown and explained."""

import math

import pytest

from magman.quantities import METRICS, metric_rows, metric_summary, to_display, unmeasured


def test_display_units_convert_only_their_own_quantity():
    assert to_display(0.0123, "m", "mm") == pytest.approx(12.3)
    assert to_display(0.243, "m/s", "mm/s") == pytest.approx(243.0)
    assert to_display(math.pi, "rad", "deg") == pytest.approx(180.0)
    assert to_display(2.5e-4, "s", "us") == pytest.approx(250.0)
    with pytest.raises(ValueError, match="converts m"):
        to_display(0.2, "m/s", "mm")


def test_every_metric_row_has_a_unit_and_display_digits():
    metrics = {"escaped": False, "speed_mean": 0.2432, "cross_rms": 4.991e-4, "coil_mean": 0.08697,
               "frames_dropped": 0, "steady_time": float("nan"), "new_metric": 1.25, "scenario": "sync2"}
    rows = dict((name, (text, unit)) for name, text, unit in metric_rows(metrics, every=True))
    assert rows["escaped"] == ("no", "yes/no")
    assert rows["speed_mean"] == ("243", "mm/s")
    assert rows["cross_rms"] == ("0.50", "mm")
    assert rows["coil_mean"] == ("8.7", "%")
    assert rows["frames_dropped"] == ("0", "count")
    assert rows["steady_time"] == ("n/a", "s")
    assert rows["new_metric"] == ("1.25", "SI") and rows["scenario"] == ("sync2", "text")
    assert all(unit for _, unit in rows.values())
    shown = [name for name, _, _ in metric_rows(metrics)]
    assert "new_metric" not in shown and shown.index("steady_time") < shown.index("coil_mean")  # schema order


def test_schema_entries_are_consistent():
    for entry in METRICS.values():
        assert entry.description and entry.digits >= 0
        if entry.display != entry.unit:
            to_display(1.0, entry.unit if entry.unit != "1" else "1", entry.display)  # a valid pairing


def test_summary_line_breaks_between_metrics_and_nan_headlines_are_found():
    metrics = {"steady_time": 1.667, "speed_mean": 0.2432, "speed_std": 0.0142, "cross_rms": 0.0005}
    text = metric_summary(metrics, width=40)
    assert all(len(line) <= 41 for line in text.splitlines())
    assert "speed_mean 243 mm/s" in text.replace("\n", " ")
    assert unmeasured({"track_rms": float("nan"), "track_max": float("nan"), "coil_mean": 0.1}) == ["track_rms"]
    assert unmeasured({"track_rms": None}) == ["track_rms"] and unmeasured({"track_rms": 0.001}) == []
