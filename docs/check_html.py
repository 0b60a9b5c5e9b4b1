"""Open built HTML pages in headless Chromium and fail on a console error or an image that did not load.

Usage::

    python docs/check_html.py docs/_build/html/index.html docs/_build/html/gallery/plot_fig5.html \\
        [--screenshot-dir DIR]

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: messages are
JSON terminated by a NUL byte, read from the browser's fd 4 and written to its fd 3), so nothing
but the standard library and Debian's ``chromium`` is needed. For every page it collects the
console's errors (``Runtime.consoleAPICalled`` of type error, ``Runtime.exceptionThrown``, and
``Log.entryAdded`` at level error, which is where a resource that failed to load is reported),
then asks the page for its images (``<img>`` elements, inline SVG excluded) that have not loaded
or have no pixels, and optionally saves a PNG screenshot. Exit status 0 when every page is clean,
1 otherwise, 2 when Chromium is missing or cannot start.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

IMAGES_JS = """
(() => Array.from(document.images)
   .filter(img => !img.complete || img.naturalWidth === 0)
   .map(img => img.currentSrc || img.src))()
"""


class Browser:
    """A headless Chromium driven over the DevTools pipe."""

    def __init__(self, exe: str, profile: str) -> None:
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()

        def child_fds() -> None:  # the browser reads commands on fd 3 and writes answers on fd 4
            os.dup2(to_browser_r, 3)
            os.dup2(from_browser_w, 4)

        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
               "--remote-debugging-pipe", f"--user-data-dir={profile}", "--window-size=1280,1600",
               "about:blank"]
        # fds 3 and 4 are set up in the child after the fork and must survive close_fds
        self.proc = subprocess.Popen(cmd, preexec_fn=child_fds, pass_fds=(3, 4),  # noqa: PLW1509 (no threads)
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 60.0) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_browser, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._read(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str, session: str, timeout: float = 60.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            for i, ev in enumerate(self.events):
                if ev.get("method") == method and ev.get("sessionId") == session:
                    return self.events.pop(i)
            self.events.append(self._read(deadline))

    def _read(self, deadline: float) -> dict:
        import select

        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no answer from Chromium")
            ready, _, _ = select.select([self._from_browser], [], [], left)
            if ready:
                chunk = os.read(self._from_browser, 1 << 16)
                if not chunk:
                    raise RuntimeError("Chromium closed the DevTools pipe")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def close(self) -> None:
        try:
            self.send("Browser.close", timeout=10)
        except (RuntimeError, TimeoutError, OSError):  # already gone: nothing to close
            self.proc.kill()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def check_page(browser: Browser, path: Path, screenshot: Path | None) -> list[str]:
    """The problems of one page: console errors, exceptions, failed loads, images without pixels."""
    target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
    session = browser.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
    for domain in ("Page", "Runtime", "Log"):
        browser.send(f"{domain}.enable", session=session)
    browser.events.clear()
    browser.send("Page.navigate", {"url": path.resolve().as_uri()}, session=session)
    browser.wait_event("Page.loadEventFired", session)
    time.sleep(1.0)  # let scripts that run after load (MathJax) report their errors
    problems = []
    for ev in browser.events:
        if ev.get("sessionId") != session:
            continue
        method, params = ev.get("method"), ev.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") == "error":
            args = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
            problems.append(f"console error: {args}")
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            problems.append(f"exception: {details.get('exception', {}).get('description') or details.get('text')}")
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            entry = params["entry"]
            problems.append(f"log error: {entry.get('text')} {entry.get('url', '')}".strip())
    broken = browser.send("Runtime.evaluate", {"expression": IMAGES_JS, "returnByValue": True},
                          session=session)["result"].get("value", [])
    problems += [f"image did not load: {src}" for src in broken]
    if screenshot is not None:
        shot = browser.send("Page.captureScreenshot", {"format": "png"}, session=session)
        screenshot.write_bytes(base64.b64decode(shot["data"]))
    browser.send("Target.closeTarget", {"targetId": target})
    return problems


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pages", nargs="+", type=Path)
    parser.add_argument("--screenshot-dir", type=Path, default=None)
    args = parser.parse_args(argv)
    exe = chromium()
    if exe is None:
        print("check_html: Chromium is not installed (Debian package 'chromium')", file=sys.stderr)
        return 2
    missing = [p for p in args.pages if not p.is_file()]
    if missing:
        print(f"check_html: no such page: {', '.join(map(str, missing))}", file=sys.stderr)
        return 1
    if args.screenshot_dir:
        args.screenshot_dir.mkdir(parents=True, exist_ok=True)
    failed = 0
    with tempfile.TemporaryDirectory() as profile:
        browser = Browser(exe, profile)
        try:
            for page in args.pages:
                name = "_".join(page.resolve().parts[-2:]).removesuffix(".html")  # index.html of two folders
                shot = args.screenshot_dir / f"{name}.png" if args.screenshot_dir else None
                problems = check_page(browser, page, shot)
                print(f"check_html: {page}: {'ok' if not problems else f'{len(problems)} problem(s)'}")
                for p in problems:
                    print(f"  {p}")
                failed += bool(problems)
        except (RuntimeError, TimeoutError) as exc:
            print(f"check_html: Chromium failed: {exc}", file=sys.stderr)
            return 2
        finally:
            browser.close()
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
