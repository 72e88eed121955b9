"""A screenshot of TensorBoard's HParams table, taken with headless Chromium (docs/tracking.md).

    python scripts/hparams_screenshot.py LOGDIR OUT.png [--metrics TAG,TAG,...]

Starts `tensorboard --logdir LOGDIR` on 127.0.0.1, opens its HParams tab in headless Chromium
through the DevTools protocol (the `websockets` client the project already depends on), shows only
the metric columns whose tags end with one of `--metrics` (the view shows every logged scalar by
default, too many columns for one picture), hides the hyperparameters that are the same in every
trained session, and saves the page as a PNG. Needs `chromium` on the PATH.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--hide-scrollbars")  # fmt: skip
LOAD_S = 30  # the dashboard loads its sessions lazily; a 2-core machine needs this long
# Every paper-checkbox of the page, through the dashboard's shadow roots, with a label.
CHECKBOXES = """(() => { const out = []; const walk = (root) => { for (const el of
root.querySelectorAll('*')) { if (el.shadowRoot) walk(el.shadowRoot);
if (el.tagName === 'PAPER-CHECKBOX' && el.textContent.trim()) out.push(el); } };
walk(document); return out; })()"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(url: str, seconds: float = 90) -> Any:
    deadline = time.time() + seconds
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5) as reply:
                return json.loads(reply.read())
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.5)


class Page:
    """One Chromium tab driven over the DevTools protocol."""

    def __init__(self, ws: Any) -> None:
        self.ws, self.n = ws, 0

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.n += 1
        await self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            message = json.loads(await self.ws.recv())
            if message.get("id") == self.n:
                return message.get("result", {})

    async def js(self, expression: str) -> Any:
        reply = await self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return reply.get("result", {}).get("value")


async def capture(debug_port: int, url: str, out: Path, metrics: list[str], hide: list[str],
                  width: int, height: int) -> None:  # fmt: skip
    import websockets

    tabs = wait_for(f"http://127.0.0.1:{debug_port}/json")
    target = next(t for t in tabs if t["type"] == "page")["webSocketDebuggerUrl"]
    async with websockets.connect(target, max_size=2**28) as ws:
        page = Page(ws)
        await page.call("Page.enable")
        await page.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                        deviceScaleFactor=1, mobile=False)  # fmt: skip
        await page.call("Page.navigate", url=url)
        await asyncio.sleep(LOAD_S)
        boxes = await page.js(f"{CHECKBOXES}.map(e => [e.textContent.trim(), !!e.checked])")
        for index, (label, checked) in enumerate(boxes or []):
            metric = "/" in label  # metric columns are `group.tag`; hyperparameters have no `/`
            want = any(label.endswith(m) for m in metrics) if metric else label not in hide
            if checked != want and (metric or label in hide):
                await page.js(f"{CHECKBOXES}[{index}].click()")
        await asyncio.sleep(3)
        shot = await page.call("Page.captureScreenshot", format="png")
        out.write_bytes(base64.b64decode(shot["data"]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("logdir", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--metrics", default="success/in_domain,loss/action,loss/video")
    parser.add_argument("--hide", default="action_out_init",
                        help="hyperparameter columns to hide (comma-separated)")  # fmt: skip
    parser.add_argument("--width", type=int, default=1800)
    parser.add_argument("--height", type=int, default=400)
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        sys.exit("error: needs chromium on the PATH (Debian: apt-get install chromium)")
    tb_port, debug_port = free_port(), free_port()
    board = Path(sys.executable).with_name("tensorboard")
    server = subprocess.Popen(
        [str(board), "--logdir", str(args.logdir), "--host", "127.0.0.1", "--port", str(tb_port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as profile:
        browser = subprocess.Popen(
            [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
             f"--remote-debugging-port={debug_port}", "--remote-debugging-address=127.0.0.1",
             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            wait_for(f"http://127.0.0.1:{tb_port}/data/runs")
            asyncio.run(capture(debug_port, f"http://127.0.0.1:{tb_port}/#hparams", args.out,
                                args.metrics.split(","), args.hide.split(","), args.width,
                                args.height))  # fmt: skip
        finally:
            browser.terminate()
            server.terminate()
            browser.wait()
            server.wait()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
