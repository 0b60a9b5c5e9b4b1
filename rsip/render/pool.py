"""Rendering the frames of one scene in several processes (each with its own EGL context).

A frame is a pure function of its time, so frames can be rendered anywhere. The calling process
renders with its own Scene; ``workers - 1`` helper processes (``python -c`` running
:func:`_worker_main`, so no ``if __name__ == "__main__"`` guard is needed in the caller's
script) each build the same Scene, with their own EGL context, from ``Scene.options``. The
frames are cut into contiguous chunks of ``_CHUNK_FRAMES``; the caller hands the next chunk to
whichever process is free (a worker once it is ready: its start-up takes about a second), at
most ``2 workers`` chunks ahead of the one being written, and yields the frames strictly in
order. Worker protocol: the job (scene options, frame times, chunk size) is a pickle file named
on the command line; stdin gets one chunk index per line (EOF: exit); stdout returns
``(index, count)`` as two little-endian int64 and ``count`` raw RGB frames per chunk, and
``(-1, 0)`` once, when the worker's scene is built and has rendered a first frame.
"""

from __future__ import annotations

import collections
import math
import os
import pickle
import queue
import struct
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from rsip.render.scene import RenderError, Scene, check_egl

_CHUNK_FRAMES = 8
_MIN_FRAMES_PER_PROCESS = 40  # below this a process costs more to start than it saves
_HEADER = struct.Struct("<qq")


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def _workers(workers: int | None, n_frames: int) -> int:
    """Processes to render ``n_frames`` with: ``workers``, or one per usable CPU when None."""
    if workers is None:
        return max(1, min(_usable_cpus(), n_frames // _MIN_FRAMES_PER_PROCESS))
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (or None: one per CPU), got {workers!r}")
    return max(1, min(int(workers), -(-n_frames // _CHUNK_FRAMES)))


def _read_exact(f, n: int) -> bytes | None:
    buf = f.read(n)
    return buf if buf is not None and len(buf) == n else None


def _worker_command(job: Path) -> list[str]:
    # The worker imports this very package (the caller's rsip, wherever it lies) under a bare
    # ``rsip`` package: rsip's __init__ imports scipy and the models (seconds of start-up), none of
    # which rendering needs.
    pkg = str(Path(__file__).resolve().parents[1])
    code = ("import sys, types; p = types.ModuleType('rsip'); p.__path__ = [sys.argv[1]]; "
            "sys.modules['rsip'] = p; "
            "from rsip.render.pool import _worker_main; sys.exit(_worker_main(sys.argv[2]))")
    return [sys.executable, "-c", code, pkg, str(job)]


def _worker_main(job_path: str) -> int:
    """Body of a render worker process (see the protocol above)."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed (MuJoCo warnings included) must not mix with the frames
    sys.stdout = sys.stderr
    inp = sys.stdin.buffer
    job = pickle.loads(Path(job_path).read_bytes())
    times, chunk = job["times"], job["chunk"]
    with Scene(**job["scene"]) as scene:
        scene.render(times[0])  # the first frame compiles the renderer's shaders
        out.write(_HEADER.pack(-1, 0))
        out.flush()
        for line in inp:
            j = int(line)
            ts = times[j * chunk:(j + 1) * chunk]
            out.write(_HEADER.pack(j, len(ts)))
            for ti in ts:
                out.write(scene.render(ti).tobytes())
            out.flush()
    out.close()
    return 0


class _Worker:
    """One helper process and the thread that reads its frames into the shared ``results`` queue."""

    def __init__(self, index: int, job: Path, shape: tuple[int, int, int], results: queue.Queue):
        self.index = index
        self.shape = shape
        self.pending: collections.deque[int] = collections.deque()
        self.ready = False
        self.stderr = tempfile.TemporaryFile()  # noqa: SIM115 - closed by close()
        env = dict(os.environ, MUJOCO_GL="egl")
        self.proc = subprocess.Popen(_worker_command(job), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.stderr, env=env)
        self.thread = threading.Thread(target=self._read, args=(results,), daemon=True)
        self.thread.start()

    def _read(self, results: queue.Queue) -> None:
        size = math.prod(self.shape)
        f = self.proc.stdout
        while True:
            head = _read_exact(f, _HEADER.size)
            if head is None:
                results.put((self, None, None))
                return
            j, n = _HEADER.unpack(head)
            if j < 0:
                results.put((self, j, None))
                continue
            buf = _read_exact(f, n * size)
            if buf is None:
                results.put((self, None, None))
                return
            results.put((self, j, np.frombuffer(buf, dtype=np.uint8).reshape((n,) + self.shape)))

    def request(self, j: int) -> None:
        self.pending.append(j)
        self.proc.stdin.write(f"{j}\n".encode())
        self.proc.stdin.flush()

    def failure(self) -> RenderError:
        try:
            rc = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            rc = None
        self.stderr.seek(0)
        tail = self.stderr.read().decode(errors="replace").strip()[-2000:]
        if self.pending:
            j = self.pending[0]
            what = f"before returning frames {j * _CHUNK_FRAMES} to {(j + 1) * _CHUNK_FRAMES - 1}"
        else:
            what = "before it was ready" if not self.ready else "between chunks"
        return RenderError(f"render worker {self.index} (pid {self.proc.pid}) stopped with exit code {rc} "
                           f"{what}; its error output: {tail or '(none)'}")

    def close(self, *, kill: bool) -> None:
        if kill and self.proc.poll() is None:
            self.proc.kill()
        try:
            self.proc.stdin.close()
        except OSError:  # the worker is gone already
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.thread.join(timeout=10)
        self.proc.stdout.close()
        self.stderr.close()


def _render_ordered(scene: Scene, times: np.ndarray, workers: int) -> Iterator[np.ndarray]:
    """Frames of ``scene`` at ``times (nf,)``, in order, rendered by ``workers`` processes.

    ``workers = 1`` renders here only. The frames are the same, pixel for pixel, whatever
    ``workers`` is (each is ``Scene.render`` at its time, in a scene built from the same options).
    """
    times = np.asarray(times, dtype=float)
    if workers <= 1:
        for ti in times:
            yield scene.render(ti)
        return
    check_egl()
    n_chunks = -(-len(times) // _CHUNK_FRAMES)
    window = 2 * workers
    results: queue.Queue = queue.Queue()
    pool: list[_Worker] = []
    clean = False
    tmp = tempfile.TemporaryDirectory(prefix="rsip-render-")
    try:
        job = Path(tmp.name) / "job.pkl"
        job.write_bytes(pickle.dumps({"scene": scene.options, "times": times, "chunk": _CHUNK_FRAMES}))
        for k in range(workers - 1):
            pool.append(_Worker(k + 1, job, (scene.height, scene.width, 3), results))
        done: dict[int, np.ndarray] = {}
        claimed = cursor = 0

        def take(w: _Worker, j, frames) -> None:
            if j is None:
                raise w.failure()
            if j < 0:
                w.ready = True
                return
            if not w.pending or w.pending.popleft() != j:
                raise RenderError(f"render worker {w.index} returned chunk {j} out of order")
            done[j] = frames

        while cursor < n_chunks:
            limit = min(n_chunks, cursor + window)
            while not results.empty():
                take(*results.get())
            for w in pool:
                while w.ready and len(w.pending) < 2 and claimed < limit:
                    w.request(claimed)
                    claimed += 1
            if cursor in done:
                yield from done.pop(cursor)
                cursor += 1
            elif claimed < limit:  # render the next unclaimed chunk here
                j, claimed = claimed, claimed + 1
                done[j] = [scene.render(ti) for ti in times[j * _CHUNK_FRAMES:(j + 1) * _CHUNK_FRAMES]]
            else:
                take(*results.get())
        clean = True
    finally:
        for w in pool:
            w.close(kill=not clean)
        tmp.cleanup()
