"""A small Chrome DevTools Protocol client for the dashboard's browser test: Debian's
headless Chromium with ``--remote-debugging-port=0`` on 127.0.0.1 (it prints the browser's
websocket address on stderr), one page target driven over that websocket (``websockets``'
sync client). Only what the test needs: open a page, evaluate JavaScript (promises awaited),
reload, take a screenshot. The browser runs in its own process group and is ended by it."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

from websockets.sync.client import connect

_LISTENING = re.compile(rb"DevTools listening on (ws://127\.0\.0\.1:\d+/\S+)")


class CDPError(RuntimeError):
    pass


class Browser:
    """``with Browser(chromium, tmp) as b: b.open(url); b.evaluate("1 + 1")``."""

    def __init__(self, chromium: str, profile: Path, size: tuple[int, int] = (1280, 900)):
        cmd = [
            chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            "--no-first-run", "--no-default-browser-check", "--disable-extensions",
            "--disable-background-networking", "--remote-debugging-address=127.0.0.1",
            "--remote-debugging-port=0", f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}", "about:blank",
        ]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
        )
        self.size = size
        self._id = 0
        self.session: str | None = None
        self._stack = contextlib.ExitStack()
        try:
            address = self._address(30.0)
            self.ws = self._stack.enter_context(connect(address, max_size=None, open_timeout=20))
        except BaseException:
            self.close()
            raise

    def _address(self, timeout_s: float) -> str:
        assert self.proc.stderr is not None
        os.set_blocking(self.proc.stderr.fileno(), False)
        seen, end = b"", time.monotonic() + timeout_s
        while time.monotonic() < end:
            chunk = self.proc.stderr.read() or b""
            seen += chunk
            if m := _LISTENING.search(seen):
                return m.group(1).decode()
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise CDPError(f"chromium gave no DevTools address: {seen.decode(errors='replace')}")

    def send(self, method: str, timeout_s: float = 30.0, **params: Any) -> dict[str, Any]:
        """One command; events that arrive before its reply are dropped."""
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if self.session and not method.startswith("Target."):
            msg["sessionId"] = self.session
        self.ws.send(json.dumps(msg))
        end = time.monotonic() + timeout_s
        while True:
            reply = json.loads(self.ws.recv(timeout=max(0.1, end - time.monotonic())))
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise CDPError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def open(self, url: str) -> None:
        """A new page at ``url``, attached; returns once the document is complete."""
        target = self.send("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.send("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        self.send("Page.enable")
        width, height = self.size  # the viewport itself (the window holds some chrome too)
        self.send("Emulation.setDeviceMetricsOverride", width=width, height=height,
                  deviceScaleFactor=1, mobile=False)  # fmt: skip
        self.send("Page.navigate", url=url)
        self.wait_for("document.readyState === 'complete' && location.href !== 'about:blank'", 60.0)

    def reload(self) -> None:
        self.evaluate("window.__before_reload = true")
        self.send("Page.reload", ignoreCache=True)
        self.wait_for("document.readyState === 'complete' && !window.__before_reload", 60.0)

    def evaluate(self, expression: str) -> Any:
        """The value of ``expression`` (a promise is awaited), as JSON."""
        r = self.send(
            "Runtime.evaluate", expression=expression, awaitPromise=True, returnByValue=True
        )
        if "exceptionDetails" in r:
            raise CDPError(f"{expression!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float = 20.0) -> Any:
        """Evaluate ``expression`` until it is truthy; its value, or ``CDPError``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                value = self.evaluate(expression)
            except CDPError:  # the page is between documents
                value = None
            if value:
                return value
            time.sleep(0.1)
        raise CDPError(f"not true within {timeout_s} s: {expression}")

    def screenshot(self) -> bytes:
        return base64.b64decode(self.send("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        self._stack.close()  # the websocket
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        if self.proc.stderr is not None:
            self.proc.stderr.close()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
