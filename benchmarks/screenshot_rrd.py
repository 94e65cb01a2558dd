"""A picture of a run's view as a person sees it: the UR5 ``stress`` run's ``.rrd`` in rerun's web viewer.

Run by hand (not a test): ``python benchmarks/screenshot_rrd.py [OUT.png]`` (default
``rrd_ur5_stress.png`` in the current folder). It

1. runs ``fdo-pin sim ur5 --scenario stress --duration S --log-dir DIR --json`` (S = ``--duration``,
   default 5 s) into a temporary folder;
2. serves the ``.rrd`` with ``rerun --web-viewer`` (rerun-sdk's own viewer, compiled to WebAssembly)
   on 127.0.0.1 only, the viewer over HTTP and the recording over gRPC, on free ports;
3. points headless Chromium (Debian's ``chromium``: ``apt-get install -y chromium``) at the viewer
   and, once the viewer has had ``--wait`` seconds (default 45) to load, saves a screenshot through
   Chromium's DevTools protocol (``websockets``' client, which the test extra brings with mujoco);
4. stops the viewer and says where the PNG is.

Look at the PNG: plots still empty (axes from −1 to 1) mean the viewer had not loaded the recording
yet. With software WebGL the meshes and the series take minutes on a busy 2-core machine: give ``--wait``
more (several minutes).

Chromium is started as the machine allows it (root, no GPU, no network but localhost):
``--headless --no-sandbox --disable-gpu`` with software WebGL (SwiftShader), and the background
networking, component updates and sync turned off, in a fresh profile folder.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                  "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--hide-scrollbars")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_for_http(url: str, timeout_s: float) -> None:
    """Return once ``url`` answers; raise after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise SystemExit(f"screenshot_rrd: the web viewer did not answer at {url} in {timeout_s:.0f} s")
            time.sleep(0.5)


def screenshot(debug_port: int, wait_s: float, console: bool) -> bytes:
    """The page's PNG, taken through Chromium's DevTools protocol after ``wait_s`` seconds of real time
    (the viewer compiles its WebAssembly and loads the recording; virtual time does not wait for that);
    with ``console``, the page's console messages are printed too."""
    from websockets.sync.client import connect  # comes with mujoco (the test extra)

    wait_for_http(f"http://127.0.0.1:{debug_port}/json/version", 60)
    with urllib.request.urlopen(f"http://127.0.0.1:{debug_port}/json/list", timeout=5) as answer:
        [page] = [target for target in json.load(answer) if target["type"] == "page"]
    time.sleep(wait_s)
    with connect(page["webSocketDebuggerUrl"], max_size=2**28) as session:
        session.send(json.dumps({"id": 1, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
        while (reply := json.loads(session.recv())).get("id") != 1:
            pass
        if console:
            session.send(json.dumps({"id": 2, "method": "Runtime.enable"}))
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                try:
                    event = json.loads(session.recv(timeout=1))
                except TimeoutError:
                    break
                if event.get("method") == "Runtime.consoleAPICalled":
                    print("console:", " ".join(str(a.get("value", a.get("description", "")))[:300]
                                               for a in event["params"]["args"]))
    return base64.b64decode(reply["result"]["data"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, default=Path("rrd_ur5_stress.png"), help="the PNG to write")
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default 5)")
    parser.add_argument("--wait", type=float, default=45.0, help="seconds the viewer gets to load (default 45)")
    parser.add_argument("--size", default="1600,1000", help="window width,height in pixels (default 1600,1000)")
    parser.add_argument("--console", action="store_true", help="print the viewer page's console messages")
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    rerun = shutil.which("rerun")
    if chromium is None or rerun is None:
        raise SystemExit("screenshot_rrd: needs `chromium` (apt-get install -y chromium) and rerun-sdk's `rerun` on PATH")
    out = args.out.resolve()
    with tempfile.TemporaryDirectory(prefix="fdo-pin-screenshot-") as folder:
        folder = Path(folder)
        sim = subprocess.run([sys.executable, "-m", "fdo_pin", "sim", "ur5", "--scenario", "stress", "--duration",
                              str(args.duration), "--log-dir", str(folder / "logs"), "--json"],
                             capture_output=True, text=True, check=True)
        rrd = Path(json.loads(sim.stdout)["log"]["rrd"])
        http_port, grpc_port = free_port(), free_port()
        viewer = subprocess.Popen([rerun, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(http_port),
                                   "--port", str(grpc_port), str(rrd)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env={**os.environ, "BROWSER": "true"})  # no browser of its own
        try:
            page = f"http://127.0.0.1:{http_port}"
            wait_for_http(page, 60)
            url = f"{page}/?url=" + urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
            debug_port = free_port()
            browser = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={folder / 'profile'}",
                                        f"--window-size={args.size}", f"--remote-debugging-port={debug_port}", url],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                out.write_bytes(screenshot(debug_port, args.wait, args.console))
            finally:
                browser.terminate()
                browser.wait(timeout=10)
        finally:
            viewer.terminate()
            viewer.wait(timeout=10)
    print(f"{rrd.name} in rerun's web viewer: {out}")


if __name__ == "__main__":
    main()
