"""The ROS-free protocol classes (pkm_msgs_py.protocol), with explicit times."""

import math

import pytest

from pkm_msgs_py import protocol as pr


# ---------------------------------------------------------------------------- TokenBucket
def test_token_bucket_burst_then_rate():
    b = pr.TokenBucket(10.0)
    assert [b.take(0.0) for _ in range(12)] == [True] * 10 + [False] * 2
    assert not b.take(0.05)              # half a token back
    assert b.take(0.1)                   # one token after 0.1 s at 10/s
    assert not b.take(0.1)
    assert sum(b.take(0.1 + i * 0.01) for i in range(1, 101)) == 10    # 1 s more: 10 goals


def test_token_bucket_refill_is_capped_and_time_going_back_adds_nothing():
    b = pr.TokenBucket(2.0, burst=3)
    assert all(b.take(0.0) for _ in range(3)) and not b.take(0.0)
    assert sum(b.take(100.0) for _ in range(10)) == 3       # full again, never more than the burst
    assert not b.take(50.0)                                  # a clock going back refills nothing


def test_token_bucket_flood_of_1000_in_a_second():
    b = pr.TokenBucket(10.0)
    accepted = sum(b.take(i / 1000) for i in range(1000))
    assert 10 <= accepted <= 20


@pytest.mark.parametrize("rate, burst", [(0.0, None), (-1.0, None), (math.nan, None), (5.0, 0.5)])
def test_token_bucket_refuses_bad_settings(rate, burst):
    with pytest.raises(ValueError):
        pr.TokenBucket(rate, burst)


# ---------------------------------------------------------------------------- Lockstep
def test_lockstep_waits_quietly_until_the_loop_closes_then_warns():
    ls = pr.Lockstep(timeout=1.0, startup_period=0.2)
    assert ls.poll(0.0, peers=False) is None
    assert ls.poll(0.1, peers=True) == "start"
    ls.sent(0, 0.1)
    assert ls.poll(0.2, True) is None
    assert ls.poll(0.35, True) == "retry"            # quiet re-publication of step 0 (no peer answered)
    ls.sent(0, 0.35)
    assert ls.timeouts == 0
    assert ls.answer(0, (1.0, 2.0)) == "answered"
    assert ls.take(0.4) == (1.0, 2.0)
    ls.sent(1, 0.4)
    assert ls.poll(1.0, True) is None
    assert ls.poll(1.5, True) == "republish" and ls.timeouts == 1 and ls.waiting
    assert ls.answer(1, (0.0, 0.0)) == "resumed"


def test_lockstep_pairs_only_the_answer_to_the_outstanding_state():
    ls = pr.Lockstep(timeout=1.0)
    assert ls.answer(0, (1, 1)) is None              # before step 0 went out
    ls.sent(5, 0.0)
    assert ls.answer(4, (1, 1)) is None              # stale
    assert ls.answer(6, (1, 1)) is None              # early
    assert ls.answer(5, (1, 2)) == "answered"
    assert ls.answer(5, (9, 9)) is None              # duplicate: the first answer is kept
    assert ls.take(0.0) == (1.0, 2.0)
    assert ls.take(0.0) is None


def test_lockstep_runs_at_most_a_window_ahead_of_a_recorder():
    ls = pr.Lockstep(timeout=1.0, window=3, recorder_timeout=5.0, startup_period=0.2)
    ls.recorders.ack("rec", -1, True, 0.0)
    ls.sent(0, 0.0)
    ls.answer(0, (0, 0))
    assert ls.take(0.0) is None                       # step 0 first: the recorder must hold it
    assert ls.poll(0.1, True) is None
    assert ls.poll(0.3, True) == "retry"              # step 0 again, for a recorder that missed it
    ls.sent(0, 0.3)
    ls.recorders.ack("rec", 0, True, 0.35)
    for k in range(3):                                # steps 1..3 need step 0 only (window 3)
        if k:
            ls.sent(k, 0.4)
            ls.answer(k, (0, 0))
        assert ls.take(0.4) is not None, k
    ls.sent(3, 0.4)
    ls.answer(3, (0, 0))
    assert ls.take(0.5) is None                       # step 4 needs an ack of step 1
    assert ls.poll(3.0, True) is None                 # answered: no re-publication while held
    ls.recorders.ack("rec", 1, True, 0.6)
    assert ls.take(0.6) is not None


def test_recorder_that_stops_acknowledging_is_left_behind_then_rejoins():
    w = pr.RecorderWindow(window=2, timeout=1.0)
    w.ack("a", 10, True, 0.0)
    w.ack("b", 0, True, 0.0)
    assert w.allows(12, 0.0) == (False, [])          # b blocks
    assert w.allows(12, 0.5) == (False, [])
    assert w.allows(12, 1.0) == (True, ["b"])        # b left behind after 1 s
    assert w.live() == ["a"]
    assert w.allows(12, 1.1) == (True, [])
    assert w.ack("b", 11, True, 1.2) is True         # it moved: it is waited for again
    assert w.allows(14, 1.2) == (False, [])
    w.leave("b")
    assert w.allows(12, 1.3) == (True, [])


def test_start_waits_for_known_recorders_to_match():
    ls = pr.Lockstep(timeout=1.0, recorder_timeout=2.0)
    ls.recorders.ack("rec", -1, False, 0.0)
    assert ls.poll(0.1, True) is None
    ls.recorders.ack("rec", -1, True, 0.2)
    assert ls.poll(0.3, True) == "start"
    ls2 = pr.Lockstep(timeout=1.0, recorder_timeout=2.0)
    ls2.recorders.ack("rec", -1, False, 0.0)
    assert ls2.poll(0.1, True) is None
    assert ls2.poll(2.2, True) == "start" and ls2.dropped == ["rec"]   # bounded


# ---------------------------------------------------------------------------- realtime clock
def test_tick_clock_counts_due_and_missed_periods_and_slips_beyond_ten():
    c = pr.TickClock(h=0.001)
    assert c.due(10.0, 0) == 0
    assert c.due(10.001, 0) == 1
    assert c.due(10.004, 1) == 3 and c.missed == 2
    assert c.due(10.1, 4) == 10 and c.missed == 2 + 9 + 86       # 96 due: 10 integrated, slip
    assert c.due(10.101, 14) == 1
    assert c.jitter.n == 4 and c.jitter.max == pytest.approx(0.096 - 0.001)


def test_tick_clock_statistics_restart_one_second_after_the_loop_closes():
    c = pr.TickClock(h=0.001)
    c.due(0.0, 0)
    c.due(0.01, 0)
    assert c.missed == 9
    assert not c.closed(0.5)
    assert not c.closed(1.0)
    assert c.closed(1.5) and c.missed == 0 and c.jitter.n == 0 and c.stats_since == 1.5
    assert not c.closed(2.0)


def test_latency_log():
    lat = pr.LatencyLog()
    lat.sent(3, 1.0)
    lat.answered(3, 3, 1.0005)
    lat.answered(3, 3 + 300, 2.0)            # too old to know: ignored
    assert lat.latency.n == 1 and lat.latency.max == pytest.approx(0.0005)


# ---------------------------------------------------------------------------- controller hold
def test_reference_hold():
    h = pr.ReferenceHold(timeout=1.0)
    assert h.check(0.5, 0.0, 0.0, have_ref=False, realtime=False) is None
    assert h.check(1.5, 0.0, 0.0, have_ref=False, realtime=False) == "wait"
    assert h.check(2.5, 0.0, 0.0, have_ref=False, realtime=False) is None    # said once
    assert h.check(3.0, 0.0, 0.0, have_ref=True, realtime=False) == "hold"
    assert h.holding and h.check(4.0, 0.0, 0.0, True, False) is None
    assert h.reference() is True and not h.holding
    assert h.check(5.0, None, 3.0, have_ref=True, realtime=True) == "hold"    # realtime: stale reference


# ---------------------------------------------------------------------------- stream gaps
def test_stream_gaps():
    g = pr.StreamGaps()
    for k in [0, 1, 2, 2, 3, 7, 8, 20, 21]:        # 4-6 and 9-19 missing, one repeat
        g.add(k * 1_000_000)
    assert g.summary() == {"missing": 3 + 11, "gaps": 2, "longest": 11}
    for k in [0, 1, 3]:                             # a restart: a new segment
        g.add(k * 1_000_000)
    assert g.missing == 15


def test_stream_gaps_of_a_10_step_stream():
    g = pr.StreamGaps()
    for k in range(0, 200, 10):
        if k != 50:
            g.add(k * 1_000_000)
    assert g.summary() == {"missing": 1, "gaps": 1, "longest": 1}


def test_percentiles():
    p = pr.Percentiles()
    for i in range(1, 101):
        p.add(i * 1e-5)
    s = p.summary_us()
    assert s["n"] == 100 and s["max"] == pytest.approx(1000.0)
    assert 480 <= s["p50"] <= 540 and 970 <= s["p99"] <= 1000
