"""The observers' meshes during a run (a viewer's ``world/mesh``), off the fusion thread.

When: after every ``pipeline.mesh_every`` fusions, and every ``pipeline.mesh_every_s``
seconds while the map changes (either may be 0: off). Where:

- **In the background** (parallel mode, ``pipeline.mesh_in_background=true``, a fuser with
  :class:`~smapkit.core.capabilities.LiveMeshing`): the fusion thread only asks
  (:meth:`BackgroundMesher.request`, which never waits); the ``smapkit-mesher`` thread, at a
  lower priority (``pipeline.mesh_nice`` added to its niceness, Linux), calls the fuser's
  ``live_mesh()`` and hands the mesh to the observers. Requests made while it meshes count
  as one; an extraction with nothing fused since the last one is skipped (``live_mesh``
  returns None). ``live_mesh`` holds integration back only while it copies the blocks that
  changed; the marching cubes run beside it.
- **Inline** (sequential mode, a fuser without ``live_mesh``, or
  ``pipeline.mesh_in_background=false``): the fusion thread extracts the mesh itself when it is
  due (``live_mesh`` when the fuser has one and ``mesh_in_background`` is true, else
  ``extract_mesh``), as before, and integration waits for it.

The run's final mesh is always the fuser's full ``extract_mesh()`` after the threads end
(:meth:`~smapkit.mapping.pipeline.Pipeline.run`), whatever was meshed for observers.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from smapkit.core.os_threads import lower_priority, name_this_thread
from smapkit.core.types import Mesh

log = logging.getLogger(__name__)


class BackgroundMesher:
    """The ``smapkit-mesher`` thread: ``extract()`` (the fuser's ``live_mesh``, returning None
    when nothing changed) on each :meth:`request` and every ``every_s`` seconds (0: only on
    requests); each mesh goes to ``deliver``. ``fail(exc)`` is called with what ``extract``
    raises (a stage failure: it may raise to stop the thread), ``crash(exc)`` with anything
    else that ends the thread (an observer that raised)."""

    def __init__(self, extract: Callable[[], Mesh | None], deliver: Callable[[Mesh], None],
                 fail: Callable[[BaseException], None], crash: Callable[[BaseException], None],
                 every_s: float = 0.0, nice: int = 10, timer=None) -> None:
        self.extract, self.deliver, self.fail, self.crash = extract, deliver, fail, crash
        self.every_s = max(0.0, float(every_s))
        self.nice, self.timer = int(nice), timer
        self._wake = threading.Condition()
        self._requested = self._stopping = False
        self.requests = self.extractions = self.unchanged = 0
        self._thread: threading.Thread | None = None

    def start(self) -> "BackgroundMesher":
        self._thread = threading.Thread(target=self._loop, name="smapkit-mesher", daemon=True)
        self._thread.start()
        return self

    def request(self) -> None:
        """Ask for a mesh; returns at once (requests made while one is being made count as one)."""
        with self._wake:
            self.requests += 1
            self._requested = True
            self._wake.notify()

    def stop(self) -> None:
        """End the thread after the extraction in progress (no further one); waits for it."""
        with self._wake:
            self._stopping = True
            self._wake.notify()
        if self._thread is not None:
            self._thread.join()

    def _loop(self) -> None:
        name_this_thread("smapkit-mesher")
        lower_priority(self.nice)
        due = time.monotonic() + self.every_s
        while True:
            with self._wake:
                while not (self._requested or self._stopping):
                    if self.every_s > 0:
                        left = due - time.monotonic()
                        if left <= 0:
                            break
                        self._wake.wait(left)
                    else:
                        self._wake.wait()
                if self._stopping:
                    return
                self._requested = False
            due = time.monotonic() + self.every_s
            try:
                self._once()
            except BaseException as exc:  # surfaced by the pipeline
                self.crash(exc)
                return

    def _once(self) -> None:
        t0 = time.perf_counter()
        try:
            mesh = self.extract()
        except Exception as exc:  # a stage failure: the policy decides (a raise ends the thread)
            self.fail(exc)
            return
        if mesh is None:
            self.unchanged += 1
            return
        if self.timer is not None:
            self.timer.record("meshing", (time.perf_counter() - t0) * 1e3)
        self.extractions += 1
        self.deliver(mesh)
