"""`ssrl.engine.timing.side_by_side`: the arithmetic every `ssrl bench` row shares."""

from __future__ import annotations

import pytest

from ssrl.engine import timing


def test_side_by_side_warms_up_then_gives_medians_per_unit_and_their_ratio(monkeypatch):
    calls = []
    monkeypatch.setattr(
        timing, "interleaved", lambda a, b, rounds: ([3.0, 1.0, 2.0], [1.0, 0.5, 2.0])
    )
    work = [0]

    def piece():
        calls.append("piece")
        work[0] = 4  # the piece counts its work as it runs

    row = timing.side_by_side(
        "x", piece, lambda: calls.append("base"), lambda: work[0], 5, "ms", "< 3", scale=1e3
    )
    assert calls == ["piece", "base"]  # one warm-up each, before timing
    assert row.measured == pytest.approx(2.0 / 4 * 1e3)
    assert row.baseline == pytest.approx(1.0 / 4 * 1e3)
    assert row.ratio == pytest.approx(2.0)
    assert (row.name, row.unit, row.target) == ("x", "ms", "< 3")
