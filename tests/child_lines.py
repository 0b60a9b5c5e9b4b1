"""Reading a child process's output with a timeout on every read (the tests that drive a child
through a handshake): a stalled child fails the test instead of hanging the suite."""

from __future__ import annotations

import queue
import threading
from typing import IO


class Lines:
    """The lines of a child's text stream, read on a daemon thread into a queue."""

    def __init__(self, stream: IO[str]):
        self._q: queue.Queue[str | None] = queue.Queue()
        self._stream = stream
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self._stream:
            self._q.put(line)
        self._q.put(None)  # end of stream

    def next(self, timeout: float) -> str | None:
        """The next line (None at the end of the stream); AssertionError after ``timeout`` s."""
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"no line from the child within {timeout} s") from None

    def until(self, prefix: str, timeout: float) -> tuple[str, str]:
        """Read up to the first line starting with ``prefix``: ``(that line, the text before it)``;
        AssertionError if the stream ends first or a read takes over ``timeout`` s."""
        before = []
        while (line := self.next(timeout)) is not None:
            if line.startswith(prefix):
                return line, "".join(before)
            before.append(line)
        raise AssertionError(f"the child's stream ended without a line starting {prefix!r}: " + "".join(before)[-3000:])

    def rest(self, timeout: float) -> str:
        """Everything up to the end of the stream (each read bounded by ``timeout`` s)."""
        out = []
        while (line := self.next(timeout)) is not None:
            out.append(line)
        return "".join(out)
