"""Rendering ahead: while a reviewer looks at a view, one background thread renders what
the next one will show (its warped preview, mask, strip sheet: files on disk), so the key
that moves on finds them there instead of decoding and warping while the person waits."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

log = logging.getLogger(__name__)


class Prefetcher:
    """One daemon thread running `render(view_id, mode)` for the view a reviewer will most
    likely open next. Only the latest request is kept: a reviewer who moved on makes the
    older guesses moot. (Rendering a view whose files exist costs a few queries.)"""

    def __init__(self, render: Callable[[int, str], object]):
        self._render = render
        self._wanted: tuple[Callable[[], int | None], str] | None = None
        self._busy = False
        self._current: int | None = None  # the view being rendered now
        self._warned = False
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None

    def ask(self, find: Callable[[], int | None], mode: str) -> None:
        """Render, in the background, the view `find()` names (it runs in the thread too:
        finding the next view is a query the key's answer should not wait for)."""
        with self._cond:
            self._wanted = (find, mode)
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._loop, name="prefetch", daemon=True)
                self._thread.start()
            self._cond.notify_all()

    def settle(self, view_id: int | None, timeout: float = 2.0) -> None:
        """Wait (at most `timeout` s) while the thread renders `view_id`: the caller is about
        to show it, and drawing the same files twice at once would make both slower."""
        with self._cond:
            self._cond.wait_for(lambda: self._current is None or self._current != view_id, timeout)

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """True once nothing is pending (for tests and benchmarks)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._wanted is None and not self._busy, timeout)

    def _loop(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._wanted is not None)
                (find, mode), self._wanted = self._wanted, None
                self._busy = True
            try:
                view_id = find()
                if view_id is not None:
                    with self._cond:
                        self._current = view_id
                    self._render(view_id, mode)
            except Exception:  # a failed guess costs nothing: the key draws the view itself
                # said once: an error here is a bug to see, not a reason to stop guessing
                (log.debug if self._warned else log.warning)("prefetch failed", exc_info=True)
                self._warned = True
            finally:
                with self._cond:
                    self._busy, self._current = False, None
                    self._cond.notify_all()
