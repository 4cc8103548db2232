"""LagMeter: how far behind its input a consumer runs, from the stamps it processes."""

from __future__ import annotations

import pytest

from osiris_ros.lag import LagMeter

PERIOD = 66_666_667  # a 15 Hz camera
OFFSET = 1_700_000_000 * 10**9  # stamps of a replayed bag against our monotonic clock: any constant


def test_a_consumer_that_keeps_up_has_no_lag_whatever_the_clock_offset_and_latency():
    meter = LagMeter()
    lags = [meter.update(OFFSET + k * PERIOD, k * PERIOD + 20_000_000 + (k % 3) * 1_000_000)
            for k in range(100)]
    assert max(lags) == pytest.approx(0.002)


def test_lag_grows_with_the_backlog_and_falls_when_the_consumer_catches_up():
    meter = LagMeter()
    now = 5 * 10**9
    lags = []
    for k in range(40):  # 40 ms more per frame than the camera gives for 20 frames, then 40 ms less
        now += PERIOD + (40_000_000 if k < 20 else -40_000_000)
        lags.append(meter.update(OFFSET + k * PERIOD, now))
    assert lags[19] == pytest.approx(19 * 0.04)
    assert lags[30] == pytest.approx(0.76 - 11 * 0.04) and lags[-1] == pytest.approx(0.0, abs=1e-9)


def test_the_reference_is_the_least_delay_of_the_window_and_a_stamp_going_back_restarts_it():
    meter = LagMeter(window_s=1.0)
    assert meter.update(0, 100) == 0.0
    assert meter.update(PERIOD, PERIOD + 300_000_100) == pytest.approx(0.3)
    # 2 s later the 100 ns delay has left the window: the 0.3 s delay is the reference now
    assert meter.update(30 * PERIOD, 30 * PERIOD + 300_000_100) == pytest.approx(0.0, abs=1e-9)
    assert meter.update(31 * PERIOD, 31 * PERIOD + 500_000_100) == pytest.approx(0.2)
    assert meter.update(0, 900_000_000) == 0.0  # the bag looped
