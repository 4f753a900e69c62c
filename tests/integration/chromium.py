"""Headless Chromium driven over the DevTools protocol on a pipe: what a user's browser shows.

Not a test module. :class:`Chromium` starts Debian's ``chromium`` with ``--headless=new
--remote-debugging-pipe`` and speaks the DevTools protocol (CDP) over the two file descriptors
that flag opens (3: commands in, 4: answers and events out; each message JSON ended by a NUL
byte) — no WebSocket client and no extra package. A :class:`Page` records what its console said
(``Runtime.consoleAPICalled``, ``Runtime.exceptionThrown``, ``Log.entryAdded``), evaluates
JavaScript and takes screenshots.

Run as a script it makes the README's screenshot of a report page::

    .venv/bin/python tests/integration/chromium.py PAGE.html --out docs/report-screenshot.png
"""

from __future__ import annotations

import argparse
import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: What to run to get it (Debian's package; `.ci/run` does this when it is missing).
INSTALL_COMMAND = "apt-get install -y chromium"
_NAMES = ("chromium", "chromium-browser", "google-chrome-stable", "google-chrome")


def find_chromium() -> str | None:
    """The browser to run: ``$GCS_ALLOC_CHROMIUM``, else the first of the usual names on PATH."""
    override = os.environ.get("GCS_ALLOC_CHROMIUM")
    if override:
        return override
    return next((p for p in map(shutil.which, _NAMES) if p), None)


class ChromiumError(RuntimeError):
    """The browser answered a command with an error, died, or did not answer in time."""


class Chromium:
    """One headless browser process; use as a context manager (it is killed on exit)."""

    def __init__(self, executable: str, *, timeout_s: float = 20.0) -> None:
        self.timeout_s = timeout_s
        self._profile = tempfile.TemporaryDirectory(prefix="gcs-alloc-chromium-")
        self._stderr = open(Path(self._profile.name) / "stderr.txt", "wb")
        cmd_r, cmd_w = os.pipe()  # we write commands, it reads fd 3
        ev_r, ev_w = os.pipe()  # it writes fd 4, we read
        # Move the child's ends above 3 and 4, so that one dup2 cannot clobber the other.
        child_in, child_out = (fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (cmd_r, ev_w))
        for fd in (cmd_r, ev_w):
            os.close(fd)

        def wire_fds() -> None:
            os.dup2(child_in, 3)
            os.dup2(child_out, 4)

        args = [executable, "--headless=new", "--remote-debugging-pipe", "--disable-gpu",
                "--no-first-run", "--no-default-browser-check", "--disable-extensions",
                "--disable-background-networking", "--disable-sync", "--mute-audio",
                "--hide-scrollbars", f"--user-data-dir={self._profile.name}", "about:blank"]
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            args.insert(1, "--no-sandbox")  # Chromium refuses to run as root with its sandbox
        self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=self._stderr,
                                     stderr=self._stderr, pass_fds=(3, 4),
                                     preexec_fn=wire_fds)  # noqa: PLW1509 - fds 3/4 are CDP's
        os.close(child_in)
        os.close(child_out)
        self._out, self._in = cmd_w, ev_r
        self._buf = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []
        try:
            self.version = self.call("Browser.getVersion")["product"]
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stderr_tail(self, chars: int = 2000) -> str:
        self._stderr.flush()
        text = (Path(self._profile.name) / "stderr.txt").read_text(errors="replace")
        return text[-chars:]

    # --- the protocol -----------------------------------------------------------------------

    def _read(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ChromiumError(f"no answer within {self.timeout_s} s; stderr: "
                                    f"{self.stderr_tail()}")
            ready, _, _ = select.select([self._in], [], [], left)
            if ready:
                chunk = os.read(self._in, 1 << 20)
                if not chunk:
                    raise ChromiumError(f"the browser closed its pipe (exit "
                                        f"{self.proc.poll()}); stderr: {self.stderr_tail()}")
                self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        message: dict[str, Any] = json.loads(raw)
        return message

    def call(self, method: str, params: dict[str, Any] | None = None,
             session: str | None = None) -> dict[str, Any]:
        """Send one command and wait for its answer; events that come meanwhile are kept."""
        self._next_id += 1
        msg: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session is not None:
            msg["sessionId"] = session
        data = json.dumps(msg).encode("utf-8") + b"\0"
        while data:
            data = data[os.write(self._out, data):]
        deadline = time.monotonic() + self.timeout_s
        while True:
            answer = self._read(deadline)
            if answer.get("id") == self._next_id:
                if "error" in answer:
                    raise ChromiumError(f"{method}: {answer['error']}")
                result: dict[str, Any] = answer.get("result", {})
                return result
            if "method" in answer:
                self.events.append(answer)

    def wait_event(self, method: str, session: str | None) -> dict[str, Any]:
        """The first event ``method`` (of ``session``) not yet waited for."""
        deadline = time.monotonic() + self.timeout_s
        k = 0
        while True:
            for ev in self.events[k:]:
                k += 1
                if ev["method"] == method and ev.get("sessionId") == session \
                        and not ev.get("_waited"):
                    ev["_waited"] = True
                    return ev
            self.events.append(self._read(deadline))

    # --- pages ----------------------------------------------------------------------------

    def open(self, url: str, *, width: int = 1200, height: int = 900) -> Page:
        """A new tab showing ``url``, loaded (its ``load`` event fired)."""
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target,
                                                      "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            self.call(f"{domain}.enable", session=session)
        self.call("Emulation.setDeviceMetricsOverride", {
            "width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
            session=session)
        page = Page(self, target, session)
        nav = self.call("Page.navigate", {"url": url}, session=session)
        if nav.get("errorText"):
            raise ChromiumError(f"cannot open {url}: {nav['errorText']}")
        self.wait_event("Page.loadEventFired", session)
        return page

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.call("Browser.close")
            except (ChromiumError, OSError):
                pass
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for fd in (self._out, self._in):
            try:
                os.close(fd)
            except OSError:
                pass
        self._stderr.close()
        self._profile.cleanup()


class Page:
    """One tab: what its console said, JavaScript, screenshots."""

    def __init__(self, browser: Chromium, target: str, session: str) -> None:
        self.browser, self.target, self.session = browser, target, session

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression (a promise is awaited), as JSON data."""
        got = self.browser.call("Runtime.evaluate", {
            "expression": expression, "returnByValue": True, "awaitPromise": True},
            session=self.session)
        if "exceptionDetails" in got:
            raise ChromiumError(f"JavaScript failed: {got['exceptionDetails']}")
        return got["result"].get("value")

    def console_problems(self) -> list[str]:
        """Every console error, failed assertion, uncaught exception and browser-logged error
        (a resource that did not load, ...) of this page so far."""
        self.evaluate("0")  # let events that are already on their way arrive
        out = []
        for ev in self.browser.events:
            if ev.get("sessionId") != self.session:
                continue
            p = ev.get("params", {})
            if ev["method"] == "Runtime.consoleAPICalled" and p.get("type") in ("error",
                                                                                "assert"):
                out.append("console." + p["type"] + ": " + " ".join(
                    str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
            elif ev["method"] == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                out.append("uncaught: " + str(d.get("exception", {}).get("description")
                                              or d.get("text")))
            elif ev["method"] == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                e = p["entry"]
                out.append(f"log ({e.get('source')}): {e.get('text')} {e.get('url', '')}")
        return out

    def screenshot(self, *, height: int | None = None, scale: float = 1.0) -> bytes:
        """A PNG of the page from its top: ``height`` CSS pixels of it (None: all of it)."""
        metrics = self.browser.call("Page.getLayoutMetrics", session=self.session)
        size = metrics.get("cssContentSize") or metrics["contentSize"]
        width, full = int(size["width"]), int(size["height"])
        clip = {"x": 0, "y": 0, "width": width, "height": min(full, height or full),
                "scale": scale}
        shot = self.browser.call("Page.captureScreenshot", {
            "format": "png", "captureBeyondViewport": True, "clip": clip},
            session=self.session)
        return base64.b64decode(shot["data"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Screenshot an HTML page in headless Chromium.")
    p.add_argument("page", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--width", type=int, default=1200)
    p.add_argument("--height", type=int, default=None, help="CSS pixels from the top")
    p.add_argument("--scale", type=float, default=1.0)
    args = p.parse_args(argv)
    exe = find_chromium()
    if exe is None:
        print(f"no Chromium found: {INSTALL_COMMAND}", file=sys.stderr)
        return 2
    with Chromium(exe) as browser:
        page = browser.open(args.page.resolve().as_uri(), width=args.width)
        problems = page.console_problems()
        png = page.screenshot(height=args.height, scale=args.scale)
    args.out.write_bytes(png)
    print(f"{args.out}: {len(png)} bytes ({browser.version})"
          + (f"; console: {problems}" if problems else ""))
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
