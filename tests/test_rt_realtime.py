"""Real-time settings: each reports whether it took effect and none raises when refused."""

from __future__ import annotations

import gc
import os

import pytest

from rt import realtime
from rt.errors import RtConfigError
from rt.realtime import RealtimeConfig, RealtimeSession


def test_refused_settings_are_reported_not_raised(monkeypatch):
    def refuse(*a, **k):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    monkeypatch.setattr(realtime, "_libc", lambda: None)
    cfg = RealtimeConfig(fifo_priority=80, cpus=(0,), lock_memory=True, freeze_gc=False)
    with RealtimeSession(cfg) as rep:
        assert rep.sched_fifo is False and rep.priority == 0
        assert rep.mlockall is False
        assert len(rep.messages) == 3
        assert any("SCHED_FIFO" in m for m in rep.messages)
        assert any("affinity" in m for m in rep.messages)
        assert any("mlockall" in m for m in rep.messages)


def test_gc_frozen_and_disabled_inside_and_restored_after():
    assert gc.isenabled()
    with RealtimeSession(RealtimeConfig(freeze_gc=True)) as rep:
        assert rep.gc_frozen and not gc.isenabled()
        assert gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_real_settings_on_this_machine_take_effect_or_say_why():
    before_policy = os.sched_getscheduler(0)
    before_aff = os.sched_getaffinity(0)
    cfg = RealtimeConfig(fifo_priority=10, cpus=(min(before_aff),), lock_memory=True)
    with RealtimeSession(cfg) as rep:
        assert rep.sched_fifo or any("SCHED_FIFO" in m for m in rep.messages)
        assert rep.mlockall or any("mlockall" in m for m in rep.messages)
        assert rep.affinity
        assert set(rep.as_dict()) >= {"sched_fifo", "mlockall", "affinity"}
    assert os.sched_getscheduler(0) == before_policy
    assert os.sched_getaffinity(0) == before_aff


def test_invalid_config_names_the_value():
    with pytest.raises(RtConfigError, match="fifo_priority = 120"):
        RealtimeConfig(fifo_priority=120)
    with pytest.raises(RtConfigError, match="cpus"):
        RealtimeConfig(cpus=(-1,))


def test_timer_slack_is_set_and_restored():
    before = realtime.get_timer_slack()
    with RealtimeSession(RealtimeConfig(timer_slack_ns=1, freeze_gc=False)) as rep:
        assert rep.timer_slack_ns == 1 or rep.messages
    assert realtime.get_timer_slack() == before
    with pytest.raises(RtConfigError, match="timer_slack_ns = 0"):
        RealtimeConfig(timer_slack_ns=0)
