"""Log output that never blocks the console.

The access log writes a line per request from the event loop. A ``StreamHandler`` on stderr
writes synchronously, so a console whose stderr is a pipe nobody reads (a supervisor that
captures it and stalls, a parent process that stopped reading) stopped answering every request
once the pipe's 64 KiB were full, the pose websocket included. Here the loop only puts the record
on a bounded queue; a :class:`LogWriter` thread does the writing. When the
queue is full (the writer is stuck), records are dropped and counted, and the next record that
fits is preceded by one line saying how many were lost. The audit trail is not affected: it is in
the store (``storage.auth``), and the log only mirrors it.
"""
from __future__ import annotations

import logging
import logging.handlers
import queue
import threading


class DroppingQueueHandler(logging.handlers.QueueHandler):
    """A ``QueueHandler`` on a bounded queue that drops (and counts) instead of blocking or raising."""

    def __init__(self, q: queue.Queue):
        super().__init__(q)
        self.dropped = 0  # records lost since the start
        self._unreported = 0  # lost and not yet said so in the log
        self._count_lock = threading.Lock()

    def enqueue(self, record: logging.LogRecord) -> None:
        with self._count_lock:  # put_nowait never blocks
            try:
                if self._unreported:
                    self.queue.put_nowait(logging.makeLogRecord({
                        "name": "oitrack.log", "levelno": logging.WARNING, "levelname": "WARNING",
                        "msg": f"{self._unreported} log lines dropped (the log output was not being read)"}))
                    self._unreported = 0
                self.queue.put_nowait(record)
            except queue.Full:
                self.dropped += 1
                self._unreported += 1


class LogWriter:
    """The thread that hands queued records to ``target`` (``logging.handlers.QueueListener``'s job,
    with a :meth:`stop` that gives up after a timeout: ``QueueListener.stop()`` waits for ever on a
    writer stuck in a full pipe, and bounding it would need that class's private attributes)."""

    _STOP = object()

    def __init__(self, q: queue.Queue, target: logging.Handler):
        self.queue = q
        self.target = target
        self._thread = threading.Thread(target=self._run, name="oitrack-log-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while (record := self.queue.get()) is not self._STOP:
            self.target.handle(record)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Flush what is queued, waiting at most ``timeout_s`` (a stuck stderr must not stop the exit)."""
        if not self._thread.is_alive():
            return
        try:
            self.queue.put(self._STOP, timeout=timeout_s)
        except queue.Full:
            return
        self._thread.join(timeout_s)


def start_log_queue(target: logging.Handler, loggers: dict[str, int], maxsize: int = 10000):
    """Route ``loggers`` (name -> level) through a bounded queue to ``target``, written by a thread.
    Returns ``(handler, writer)``; :func:`stop_log_queue` flushes what is queued."""
    q: queue.Queue = queue.Queue(maxsize)
    handler = DroppingQueueHandler(q)
    writer = LogWriter(q, target)
    writer.start()
    for name, level in loggers.items():
        lg = logging.getLogger(name)
        lg.setLevel(level)
        lg.addHandler(handler)
        lg.propagate = False
    return handler, writer


def stop_log_queue(writer: LogWriter, timeout_s: float = 2.0) -> None:
    """Flush what is queued, waiting at most ``timeout_s`` (a stuck stderr must not stop the exit)."""
    writer.stop(timeout_s)
