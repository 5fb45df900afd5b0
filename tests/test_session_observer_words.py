"""The journal's words for sync-link events (controller.session_observer.describe)."""

import logging

import pytest

from controller.session_observer import describe
from firmware_bridge.linkevents import LinkEventKind


@pytest.mark.parametrize("kind, words, level", [
    (LinkEventKind.CONNECT, "connected", logging.INFO),
    (LinkEventKind.DISCONNECT, "disconnected", logging.WARNING),
    (LinkEventKind.TIMEOUT, "stopped answering", logging.WARNING),
    (LinkEventKind.REBOOT, "rebooted", logging.WARNING),
])
def test_each_link_event_is_logged_with_its_frame_and_detail(caplog, kind, words, level):
    caplog.set_level(logging.DEBUG, logger="controller.session")
    describe(kind.value, 1234, {"url": "serial:///dev/vpigeon-sync", "detail": "why it happened"},
             "/tmp/s.sqlite")
    (record,) = caplog.records
    assert record.levelno == level
    assert record.getMessage() == (f"sync device serial:///dev/vpigeon-sync {words} at frame 1234: "
                                   "why it happened")


def test_a_link_event_without_detail_or_frame_says_neither(caplog):
    caplog.set_level(logging.DEBUG, logger="controller.session")
    describe(LinkEventKind.DISCONNECT.value, None, {"url": "sim://"}, "/tmp/s.sqlite")
    assert caplog.records[0].getMessage() == "sync device sim:// disconnected"
