"""The session's state changes, said through ``logging`` off the real-time path; trials kept.

:class:`ObservedSessionLog` is the session log (:class:`SessionLog`) plus one
observer thread. Every event the loop or the log records (``session_start``,
``mode``, ``stall``, ``session_end``, device disconnects, errors; never one
per frame) is also handed, as one queue put, to that thread, which

- logs it in words (``session started: ...``, ``mode playback ... from frame
  N``, ``session ended (stop) after N frames, D dropped``), so the loop thread
  never formats or writes a log line;
- for a playback ``mode`` event, hashes the trial file and stores its sha256
  and bytes in the session (:mod:`controller.session_trials`), on its own
  connection to the session file.

:meth:`ObservedSessionLog.close` lets the thread finish what is queued (so
the trials are in the file when the session is closed), then closes the log.
"""

from __future__ import annotations

import logging
import queue
import sqlite3
import threading

from controller.session_log import SessionLog
from controller.session_trials import create_table, store_trial
from firmware_bridge.linkevents import LinkEventKind

logger = logging.getLogger("controller.session")

_STOP = object()


class ObservedSessionLog(SessionLog):
    """A :class:`SessionLog` whose events are also logged (and trials stored) by an observer thread.

    Parameters
    ----------
    *args, **kwargs
        As :class:`SessionLog`.
    default_trial : str, optional
        The trial a playback ``mode`` event without one means (``session.trial``).
    """

    def __init__(self, *args, default_trial: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.default_trial = default_trial
        self.trials: list[dict] = []
        self._observed: queue.SimpleQueue = queue.SimpleQueue()
        self._observer = threading.Thread(target=self._observe, name="vpigeon-session-observer",
                                          daemon=True)
        self._trial_db: sqlite3.Connection | None = None

    def start(self) -> "ObservedSessionLog":
        self._observer.start()
        return super().start()

    def event(self, kind: str, frame_id: int | None = None, detail: dict | None = None,
              host_ns: int | None = None) -> None:
        super().event(kind, frame_id, detail, host_ns)
        self._observed.put((kind, frame_id, detail))

    def close(self) -> None:
        self._observed.put(_STOP)
        if self._observer.is_alive():
            self._observer.join(timeout=30.0)
        super().close()

    # -- the observer thread ---------------------------------------------------
    def _observe(self) -> None:
        try:
            while True:
                item = self._observed.get()
                if item is _STOP:
                    return
                try:
                    self._handle(*item)
                except Exception as exc:  # the observer must not take the session down
                    logger.error("session %s: observing event %r failed: %s", self.path, item[0], exc)
        finally:
            if self._trial_db is not None:
                self._trial_db.close()

    def _handle(self, kind: str, frame_id, detail) -> None:
        detail = detail or {}
        if kind == "mode" and detail.get("mode") == "playback":
            detail = {**detail, "trial": detail.get("trial") or self.default_trial}
            self._store_trial(frame_id or 0, detail["trial"])
        describe(kind, frame_id, detail, self.path)

    def _store_trial(self, frame_id: int, path) -> None:
        if not path:
            return
        if self._trial_db is None:
            self._trial_db = sqlite3.connect(str(self.path), timeout=10.0)
            create_table(self._trial_db)
        try:
            self.trials.append(store_trial(self._trial_db, frame_id, path))
        except OSError as exc:
            logger.warning("session %s: could not keep a copy of trial %s (%s); replay will need "
                           "the original file", self.path, path, exc.strerror or exc)


#: link event kind (firmware_bridge.linkevents) -> (log level, words)
_LINK_WORDS = {LinkEventKind.CONNECT.value: (logging.INFO, "connected"),
               LinkEventKind.DISCONNECT.value: (logging.WARNING, "disconnected"),
               LinkEventKind.TIMEOUT.value: (logging.WARNING, "stopped answering"),
               LinkEventKind.REBOOT.value: (logging.WARNING, "rebooted"),
               LinkEventKind.EDGE_COUNT.value: (logging.INFO, "counted the edges of frames without reports")}


def describe(kind: str, frame_id, detail: dict, path) -> None:
    """Log one session event in words (the observer thread's only output)."""
    at = f"frame {frame_id}" if frame_id is not None else "-"
    if kind == "session_start":
        who = ", ".join(f"{k} {detail[k]!r}" for k in ("subject", "condition") if detail.get(k))
        logger.info("session started: %s (mode %s, seed %s%s)", path, detail.get("mode"),
                    detail.get("seed"), f", {who}" if who else "")
    elif kind == "mode":
        what = {"generate": f"seed {detail.get('seed')}", "playback": f"trial {detail.get('trial')}"}
        extra = what.get(detail.get("mode"), "")
        logger.info("mode %s%s from %s", detail.get("mode"), f" ({extra})" if extra else "", at)
    elif kind == "session_end":
        logger.info("session ended (%s) after %s frames, %s dropped: %s", detail.get("reason"),
                    detail.get("frames"), detail.get("dropped"), path)
    elif kind == "stall":
        logger.warning("injected stall of %s ms at %s", detail.get("ms"), at)
    elif kind in _LINK_WORDS:
        level, words = _LINK_WORDS[kind]
        why = detail.get("detail")
        where = f" at frame {frame_id}" if frame_id is not None else ""
        logger.log(level, "sync device %s %s%s%s", detail.get("url"), words, where,
                   f": {why}" if why else "")
    elif kind == "error":
        logger.error("session error at %s: %s: %s", at, detail.get("type"), detail.get("message"))
    else:
        logger.debug("session event %s at %s: %s", kind, at, detail)
