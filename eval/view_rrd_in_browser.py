"""Open a run's ``.rrd`` in rerun's own web viewer in headless Chromium and check what it shows.

    python eval/view_rrd_in_browser.py [--rrd RUN.rrd] [--compare] [--hover X,Y] [--wait 240]

Without ``--rrd`` it records a 30-step frontier run on ``default`` with ``--log-oracle`` first
(with ``--compare``: ``l2s compare`` of frontier and oracle, and the side-by-side layout).
``rerun --serve-web`` serves the recording on 127.0.0.1; Chromium (Debian's ``chromium``, WebGL
through ANGLE's SwiftShader) opens the viewer and is driven over the DevTools protocol, in real
time (the first frame takes about 20 s on 2 cores). The script waits until the picture stops
changing, then checks that no page error or console error appeared and that each region of the
run blueprint (3D view; depth, legend and step text; the time series) is drawn (not a flat
colour), saves the screenshot to ``eval/results/rerun_viewer.png`` and prints a JSON summary
(also saved as ``eval/results/rerun_viewer.json``). Exit status 1 when a check fails. Not part
of ``make test``: it needs Chromium (``apt-get install chromium``).
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "eval" / "results"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars")
# Regions of each blueprint (run_blueprint and compare_blueprint in l2s_mj/episode_log.py) as
# x0, y0, x1, y1 fractions of the screenshot: each must be drawn (not a flat colour).
REGIONS = {
    "run": {"3D view": (0.02, 0.10, 0.58, 0.80), "depth, legend, this step": (0.62, 0.10, 0.98, 0.30),
            "time series": (0.62, 0.36, 0.98, 0.80)},
    "compare": {"3D view, first run": (0.02, 0.10, 0.48, 0.50), "3D view, second run": (0.52, 0.10, 0.98, 0.50),
                "depth images": (0.02, 0.56, 0.98, 0.68), "time series": (0.02, 0.74, 0.80, 0.90)},
}


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_for_http(url: str, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{url} did not answer within {seconds:.0f} s") from None
            time.sleep(0.5)


def stop(process: subprocess.Popen) -> None:
    """End a process started here and its children (``rerun`` runs its viewer binary as a child)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=10)


RECORDED = {
    "run": ("30-step frontier run on default with --log-oracle (320x240)",
            ["explore", "--scene", "default", "--utility", "frontier", "--steps", "30", "--width", "320",
             "--height", "240", "--log-oracle"]),
    "compare": ("l2s compare of frontier and oracle, 30 steps on default (320x240)",
                ["compare", "--scene", "default", "--utilities", "frontier,oracle", "--steps", "30"]),
}


def record(folder: Path, layout: str) -> Path:
    """Record the layout's example (``RECORDED``) into ``folder``; returns the .rrd."""
    out = folder / "run"
    arguments = RECORDED[layout][1] + (["--out", str(out)] if layout == "run" else ["--out", str(out / "run.rrd")])
    done = subprocess.run([sys.executable, "-m", "l2s_mj", *arguments], cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"l2s {layout} failed: {done.stderr.strip().splitlines()[-1]}")
    return out / "run.rrd"


class DevTools:
    """A minimal DevTools-protocol client over one page's websocket."""

    def __init__(self, socket):
        self.socket = socket
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, timeout: float = 60.0, **params) -> dict:
        self.next_id += 1
        self.socket.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            message = json.loads(self.socket.recv(timeout=max(0.1, deadline - time.monotonic())))
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def drain(self, seconds: float) -> None:
        """Collect events for ``seconds`` of real time."""
        deadline = time.monotonic() + seconds
        with contextlib.suppress(TimeoutError):
            while time.monotonic() < deadline:
                self.events.append(json.loads(self.socket.recv(timeout=max(0.05, deadline - time.monotonic()))))

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])


OFFLINE = ("net::ERR_NAME_NOT_RESOLVED", "net::ERR_INTERNET_DISCONNECTED", "TypeError: Failed to fetch")


def errors_of(events: list[dict]) -> tuple[list[str], list[str]]:
    """Page exceptions and console/log entries at error level: (errors, offline), where offline
    are the failed fetches of internet resources (web fonts, the examples manifest) that a
    machine without internet access cannot load."""
    found = []
    for event in events:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            found.append(f"exception: {details.get('exception', {}).get('description') or details.get('text')}")
        elif method == "Runtime.consoleAPICalled" and params.get("type") == "error":
            found.append("console: " + " ".join(str(arg.get("value", arg.get("description", ""))) for arg in params["args"]))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            found.append(f"log: {params['entry'].get('text')} {params['entry'].get('url', '')}".strip())
    offline = [line.splitlines()[0] for line in found if any(mark in line for mark in OFFLINE)]
    return [line for line in found if not any(mark in line for mark in OFFLINE)], offline


def region_stats(png: bytes, layout: str) -> dict:
    """Per blueprint region: the standard deviation of its pixels and its count of distinct colours."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    height, width = image.shape[:2]
    stats = {}
    for name, (x0, y0, x1, y1) in REGIONS[layout].items():
        block = image[int(y0 * height):int(y1 * height), int(x0 * width):int(x1 * width)]
        colours = len(np.unique((block // 16).reshape(-1, 3), axis=0))
        stats[name] = {"std": round(float(block.std()), 2), "colours": colours}
    return stats


def drive(tools: DevTools, viewer_url: str, wait: float, layout: str, hover=None) -> tuple:
    """Open the viewer; screenshot every 5 s until every region is drawn and the picture is still;
    then, with ``hover`` (x, y), move the mouse there and screenshot the hover card. Returns
    (seconds to settle or None, last screenshot, hover screenshot or None, WebGL renderer, canvases)."""
    for domain in ("Page", "Runtime", "Log"):
        tools.call(f"{domain}.enable")
    started = time.monotonic()
    tools.call("Page.navigate", url=viewer_url)
    previous, settled_at, png = None, None, b""
    while time.monotonic() - started < wait:
        tools.drain(5.0)
        png = tools.screenshot()
        stats = region_stats(png, layout)
        if all(cell["colours"] > 8 for cell in stats.values()) and previous == stats:
            settled_at = time.monotonic() - started
            break
        previous = stats
    if hover is not None and settled_at is not None:
        tools.call("Input.dispatchMouseEvent", type="mouseMoved", x=hover[0], y=hover[1])
        tools.drain(8.0)
        hover_png = tools.screenshot()
    else:
        hover_png = None
    webgl = tools.call("Runtime.evaluate", returnByValue=True, expression=(
        "(() => { const c = document.createElement('canvas'); const g = c.getContext('webgl2');"
        " if (!g) return 'none'; const i = g.getExtension('WEBGL_debug_renderer_info');"
        " return i ? g.getParameter(i.UNMASKED_RENDERER_WEBGL) : 'webgl2'; })()"))["result"].get("value")
    canvases = tools.call("Runtime.evaluate", expression="document.querySelectorAll('canvas').length",
                          returnByValue=True)["result"].get("value")
    return settled_at, png, hover_png, webgl, canvases


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rrd", type=Path, help="recording to open (default: record the layout's example)")
    parser.add_argument("--hover", type=lambda text: tuple(int(v) for v in text.split(",")), metavar="X,Y",
                        help="after settling, hover this pixel and save the hover card as *_hover.png")
    parser.add_argument("--compare", action="store_true", help="the recording is an l2s compare one (its layout)")
    parser.add_argument("--wait", type=float, default=240.0, help="longest wait for the picture to settle, s")
    parser.add_argument("--size", default="1600,1000", help="browser window width,height (default 1600,1000)")
    parser.add_argument("--out", type=Path, help="screenshot path (default eval/results/rerun_viewer[_compare].png)")
    args = parser.parse_args()
    layout = "compare" if args.compare else "run"
    args.out = args.out or RESULTS / ("rerun_viewer_compare.png" if args.compare else "rerun_viewer.png")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("chromium not found: apt-get install chromium", file=sys.stderr)
        return 2
    rerun = Path(sys.executable).with_name("rerun")
    with tempfile.TemporaryDirectory(prefix="l2s-browser-") as scratch:
        scratch = Path(scratch)
        rrd = args.rrd or record(scratch, layout)
        web_port, grpc_port, debug_port = free_port(), free_port(), free_port()
        processes = []
        try:
            processes.append(subprocess.Popen(
                [str(rerun), str(rrd), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port),
                 "--port", str(grpc_port), "--renderer", "webgl"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
            wait_for_http(f"http://127.0.0.1:{web_port}/", 60)
            proxy = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
            viewer_url = f"http://127.0.0.1:{web_port}/?url={proxy}&renderer=webgl"
            processes.append(subprocess.Popen(
                [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={scratch / 'profile'}",
                 f"--remote-debugging-port={debug_port}", f"--window-size={args.size}", "about:blank"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
            wait_for_http(f"http://127.0.0.1:{debug_port}/json/version", 60)
            with urllib.request.urlopen(f"http://127.0.0.1:{debug_port}/json/list", timeout=10) as answer:
                page = next(target for target in json.load(answer) if target["type"] == "page")
            from websockets.sync.client import connect

            with connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=30) as socket_:
                tools = DevTools(socket_)
                settled_at, png, hover_png, webgl, canvases = drive(tools, viewer_url, args.wait, layout, args.hover)
        finally:
            for process in reversed(processes):
                stop(process)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(png)
    if hover_png is not None:
        args.out.with_name(args.out.stem + "_hover.png").write_bytes(hover_png)
    stats = region_stats(png, layout)
    errors, offline = errors_of(tools.events)
    summary = {
        "rrd": str(rrd) if args.rrd else RECORDED[layout][0], "layout": layout,
        "viewer": " ".join(subprocess.run([str(rerun), "--version"], capture_output=True, text=True).stdout.split()[:2]),
        "browser": subprocess.run([chromium, "--version"], capture_output=True, text=True).stdout.strip(),
        "webgl_renderer": webgl, "canvases": canvases,
        "settled_after_s": None if settled_at is None else round(settled_at, 1),
        "regions": stats, "errors": errors, "offline_fetches": offline,
        "screenshot": str(args.out.relative_to(ROOT) if args.out.is_relative_to(ROOT) else args.out),
    }
    if hover_png is not None:
        summary["hover"] = {"at": list(args.hover), "screenshot": summary["screenshot"].replace(".png", "_hover.png")}
    ok = settled_at is not None and not errors and canvases and all(cell["colours"] > 8 for cell in stats.values())
    summary["ok"] = bool(ok)
    text = json.dumps(summary, indent=1)
    print(text)
    (args.out.with_suffix(".json")).write_text(text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
