"""Open the rendered reports in a real headless chromium, from disk, with no network.

The browser is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: JSON
messages separated by NUL bytes on file descriptors 3 and 4), so no websocket client is needed.
Checks: no console errors or exceptions, every ``<svg>`` has a non-zero bounding box and draws
something (its region of the screenshot is not blank), and the page screenshot is not blank.
The test is skipped, with the reason, when no chromium is installed; CI installs it.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import io
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import polars as pl
import pytest

from strapcal.report import ReportParams, render_fleet_report, render_unit_report
from strapcal.report.demo import demo_fleet_coefficients, demo_unit_inputs

pytestmark = pytest.mark.browser

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _chromium() -> str:
    env = os.environ.get("STRAPCAL_CHROMIUM")
    if env:
        return env
    for name in CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    pytest.skip(
        "chromium not found (install Debian's chromium: apt-get install chromium, "
        "or set STRAPCAL_CHROMIUM): the browser tests need a headless chromium"
    )


class DevTools:
    """A minimal DevTools protocol client over chromium's debugging pipe."""

    def __init__(self, binary: str, profile: Path) -> None:
        to_r, self._to_w = os.pipe()
        self._from_r, from_w = os.pipe()

        def wire() -> None:  # in the child: fd 3 reads commands, fd 4 writes replies
            a = fcntl.fcntl(to_r, fcntl.F_DUPFD, 10)  # above 4, so neither dup2 clobbers the other
            b = fcntl.fcntl(from_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [
                binary,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
                "--no-default-browser-check",
                "--hide-scrollbars",
                "--remote-debugging-pipe",
                f"--user-data-dir={profile}",
                "about:blank",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            preexec_fn=wire,  # the test process starts no threads of its own
            close_fds=False,  # keeps fds 3 and 4 (our own pipe ends are close-on-exec)
        )
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict[str, Any]] = []
        self.session: str | None = None

    def _read(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no DevTools message from chromium")
            ready, _, _ = select.select([self._from_r], [], [], left)
            if ready:
                chunk = os.read(self._from_r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed the DevTools pipe")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)  # type: ignore[no-any-return]

    def send(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        *,
        timeout: float = 30.0,
        browser: bool = False,
    ) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if self.session and not browser:
            msg["sessionId"] = self.session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._read(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})  # type: ignore[no-any-return]
            self.events.append(reply)

    def wait_event(self, method: str, *, timeout: float = 30.0) -> dict[str, Any]:
        for i, ev in enumerate(self.events):
            if ev.get("method") == method:
                return self.events.pop(i)
        deadline = time.monotonic() + timeout
        while True:
            ev = self._read(deadline)
            if ev.get("method") == method:
                return ev
            self.events.append(ev)

    def open_page(self) -> None:
        target = self.send("Target.createTarget", {"url": "about:blank"}, browser=True)
        attached = self.send(
            "Target.attachToTarget", {"targetId": target["targetId"], "flatten": True}, browser=True
        )
        self.session = attached["sessionId"]
        for m in ("Page.enable", "Runtime.enable", "Log.enable"):
            self.send(m)
        self.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": 1200, "height": 900, "deviceScaleFactor": 1, "mobile": False},
        )

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, TimeoutError, OSError):
            self.send("Browser.close", browser=True, timeout=5.0)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._to_w, self._from_r):
            with contextlib.suppress(OSError):
                os.close(fd)


def _errors(events: list[dict[str, Any]]) -> list[str]:
    out = []
    for ev in events:
        m, p = ev.get("method"), ev.get("params", {})
        if m == "Runtime.exceptionThrown":
            out.append(f"exception: {p.get('exceptionDetails', {}).get('text')}")
        elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append(f"console.{p['type']}: {p.get('args')}")
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            out.append(f"log: {p['entry'].get('text')} {p['entry'].get('url', '')}")
    return out


_SVG_BOXES = """JSON.stringify(Array.from(document.querySelectorAll('svg')).map(s => {
  const r = s.getBoundingClientRect();
  return [r.left + window.scrollX, r.top + window.scrollY, r.width, r.height,
          s.querySelectorAll('polyline, path, polygon, rect, circle').length];
}))"""


def _check_page(tmp_path: Path, name: str, doc: bytes) -> None:
    from PIL import Image

    page = tmp_path / f"{name}.html"
    page.write_bytes(doc)
    devtools = DevTools(_chromium(), tmp_path / f"profile-{name}")
    try:
        devtools.open_page()
        devtools.send("Page.navigate", {"url": page.as_uri()})
        devtools.wait_event("Page.loadEventFired", timeout=60.0)
        boxes = json.loads(
            devtools.send("Runtime.evaluate", {"expression": _SVG_BOXES, "returnByValue": True})[
                "result"
            ]["value"]
        )
        metrics = devtools.send("Page.getLayoutMetrics")
        height = int(min(metrics["cssContentSize"]["height"], 16000))
        shot = devtools.send(
            "Page.captureScreenshot",
            {
                "format": "png",
                "captureBeyondViewport": True,
                "clip": {"x": 0, "y": 0, "width": 1200, "height": height, "scale": 1},
            },
            timeout=120.0,
        )
        time.sleep(0.2)  # let late console messages arrive
        devtools.send("Runtime.evaluate", {"expression": "1", "returnByValue": True})
        errors = _errors(devtools.events)
    finally:
        devtools.close()
    assert not errors, errors
    n_svg = doc.decode().count("<svg")
    assert len(boxes) == n_svg > 0
    for x, y, w, h, n in boxes:
        assert w > 50 and h > 50 and n > 3, (x, y, w, h, n)
    png = base64.b64decode(shot["data"])
    (tmp_path / f"{name}.png").write_bytes(png)
    img = Image.open(io.BytesIO(png)).convert("RGB")
    assert img.size[0] == 1200 and img.size[1] >= min(height, 1000)
    small = img.resize((300, max(1, img.size[1] // 4)))
    colours = small.getcolors(maxcolors=1 << 20) or []
    assert len(colours) > 100, "screenshot has too few colours"
    white = sum(c for c, rgb in colours if rgb == (255, 255, 255))
    assert white < 0.95 * small.size[0] * small.size[1], "screenshot is almost all white"
    # every figure drew something inside its own region
    for x, y, w, h, _ in boxes:
        if y + h > img.size[1]:
            continue
        region = img.crop((int(x), int(y), int(x + w), int(y + h)))
        extrema = region.getextrema()
        assert any(lo < 200 for lo, _ in extrema), f"blank figure at y={y}"
        assert len(region.getcolors(maxcolors=1 << 20) or []) > 5, f"flat figure at y={y}"


def test_certificate_renders_in_chromium(tmp_path: Path) -> None:
    _chromium()
    inputs = demo_unit_inputs(
        unit="imu-007", seed=2, n_sessions=4, n_segments=120, n_samples=60_000
    )
    inputs["failures"] = pl.DataFrame(
        {"unit": ["imu-007"], "stage": ["thermal.fit"], "error": ["1 temperature <only>"]}
    )
    _check_page(
        tmp_path,
        "certificate",
        render_unit_report(unit="imu-007", inputs=inputs, params=ReportParams()),
    )


def test_fleet_report_renders_in_chromium(tmp_path: Path) -> None:
    _chromium()
    d = demo_fleet_coefficients(n_units=200, seed=2)
    co = d["coefficients"].with_columns(
        pl.when((pl.col("unit") == "imu-0005") & (pl.col("parameter") == "b_z"))
        .then(4.0)
        .otherwise(pl.col("value"))
        .alias("value")
    )
    doc = render_fleet_report(
        units=(), inputs={"sessions": d["sessions"], "acc_coefficients": co}, params=ReportParams()
    )
    _check_page(tmp_path, "fleet", doc)
