"""A job in a worker thread: ``Worker`` runs a baseline or an optimization off the main thread and hands
progress, per-iteration results and the outcome to the main thread through a queue (bpy is only touched
on the main thread; a synchronous worker runs in place, for background mode and scripts)."""

from __future__ import annotations

import queue
import threading
import time
import traceback
from dataclasses import dataclass, field

from ..engine.blas_threads import one_blas_thread
from ..engine.errors import Cancelled, InputError


@dataclass
class Message:
    kind: str  # 'progress' | 'iteration' | 'done' | 'error' | 'cancelled'
    data: dict = field(default_factory=dict)


class Worker:
    """Runs ``target(report, cancelled)`` in a daemon thread. ``report(kind, **data)`` queues a message
    for the main thread; ``cancelled()`` tells the target to stop (it raises Cancelled from its
    callback). The last message is 'done' (with the target's return value), 'cancelled' or 'error'."""

    def __init__(self, target, synchronous: bool = False):
        self.target = target
        self.queue: queue.Queue[Message] = queue.Queue()
        self.cancel_event = threading.Event()
        self.thread = None
        self.synchronous = synchronous
        self.started = 0.0

    def report(self, kind: str, **data) -> None:
        if self.cancel_event.is_set():
            raise Cancelled()
        self.queue.put(Message(kind, data))

    def cancelled(self) -> bool:
        return self.cancel_event.is_set()

    def _run(self):
        try:
            with one_blas_thread():  # Blender's numpy starts with a BLAS thread per core (blas_threads.py)
                result = self.target(self.report, self.cancelled)
        except Cancelled:
            self.queue.put(Message("cancelled"))
        except InputError as exc:
            self.queue.put(Message("error", {"message": str(exc), "user": True}))
        except Exception as exc:  # an internal error: keep the traceback for the console
            self.queue.put(Message("error", {"message": f"{type(exc).__name__}: {exc}", "user": False,
                                             "traceback": traceback.format_exc()}))
        else:
            self.queue.put(Message("done", {"result": result}))

    def start(self):
        self.started = time.perf_counter()
        if self.synchronous:
            self._run()
        else:
            self.thread = threading.Thread(target=self._run, name="radioptimization", daemon=True)
            self.thread.start()

    def cancel(self):
        self.cancel_event.set()

    def drain(self) -> list[Message]:
        out = []
        while True:
            try:
                out.append(self.queue.get_nowait())
            except queue.Empty:
                return out

    @property
    def alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()
