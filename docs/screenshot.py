"""Screenshot of a trial in Rerun's web viewer, rendered by headless Chromium (Debian's package).

    .venv/bin/python docs/screenshot.py [RRD] [--out docs/viewer.png] [--wait 30] [--size 1600x1000]

Without RRD it records the demonstration trial (hamr_cosim.viz.demo: a trot-like motion made from
the model, not a simulation). It serves the recording with the web viewer that ships with
rerun-sdk (`rerun --serve-web`), opens it in headless Chromium (software WebGL: SwiftShader),
waits `--wait` real seconds for the viewer to load and render, and captures the page through the
DevTools protocol. Chromium is installed with apt-get when it is missing (needs root or sudo).
Only local servers are used; no internet access is needed.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def ensure_chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe:
        return exe
    sudo = [] if os.geteuid() == 0 else ["sudo"]
    subprocess.run([*sudo, "apt-get", "update", "-qq"], check=True)
    subprocess.run([*sudo, "apt-get", "install", "-y", "-qq", "--no-install-recommends", "chromium"], check=True,
                   env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})
    return shutil.which("chromium")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 30) -> None:
    deadline = time.time() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.time() > deadline:
                raise TimeoutError(f"nothing listens on port {port}") from None
            time.sleep(0.2)


class DevTools:
    """A minimal WebSocket client for one DevTools target (text frames, client-masked)."""

    def __init__(self, ws_url: str):
        assert ws_url.startswith("ws://")
        hostport, path = ws_url[5:].split("/", 1)
        host, port = hostport.split(":")
        self.sock = socket.create_connection((host, int(port)), timeout=120)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        response = b""
        while b"\r\n\r\n" not in response:
            response += self.sock.recv(4096)
        if b" 101 " not in response.split(b"\r\n", 1)[0]:
            raise ConnectionError(response.decode(errors="replace"))
        self.buffer = response.split(b"\r\n\r\n", 1)[1]
        self.next_id = 0

    def _recv_exact(self, n: int) -> bytes:
        while len(self.buffer) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("DevTools connection closed")
            self.buffer += chunk
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out

    def _send(self, text: str) -> None:
        payload = text.encode()
        head = bytes([0x81])
        n = len(payload)
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def _recv(self) -> str:
        data = b""
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._recv_exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._recv_exact(8))[0]
            data += self._recv_exact(n)
            if b0 & 0x80:
                return data.decode()

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        self._send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self._recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]


def _stop(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def screenshot(rrd: Path, out: Path, wait: float, size: str) -> dict:
    chromium = ensure_chromium()
    rerun = str(Path(sys.executable).parent / "rerun")
    web_port, grpc_port, debug_port = free_port(), free_port(), free_port()
    width, height = size.split("x")
    procs = []
    profile = Path(tempfile.mkdtemp(prefix="hamr-cosim-chromium-"))
    try:
        procs.append(subprocess.Popen([rerun, "--serve-web", "--web-viewer-port", str(web_port), "--port", str(grpc_port),
                                       str(rrd)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        wait_port(web_port)
        wait_port(grpc_port)
        url = f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
        procs.append(subprocess.Popen([
            chromium, "--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run", "--hide-scrollbars", f"--user-data-dir={profile}",
            f"--window-size={width},{height}", f"--remote-debugging-port={debug_port}", url,
        ], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        wait_port(debug_port)
        targets = []
        for _ in range(50):
            targets = [t for t in json.load(urllib.request.urlopen(f"http://127.0.0.1:{debug_port}/json"))
                       if t.get("type") == "page"]
            if targets:
                break
            time.sleep(0.2)
        dt = DevTools(targets[0]["webSocketDebuggerUrl"])
        time.sleep(wait)
        info = dt.call("Runtime.evaluate", expression="JSON.stringify({webgpu: !!navigator.gpu, "
                       "webgl2: !!document.createElement('canvas').getContext('webgl2'), title: document.title})",
                       returnByValue=True)["result"]["value"]
        png = base64.b64decode(dt.call("Page.captureScreenshot", format="png")["data"])
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(png)
        return {"file": str(out), "bytes": len(png), "browser": json.loads(info)}
    finally:
        for p in reversed(procs):
            _stop(p)
        shutil.rmtree(profile, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rrd", nargs="?", type=Path)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "viewer.png")
    parser.add_argument("--wait", type=float, default=30.0)
    parser.add_argument("--size", default="1600x1000")
    args = parser.parse_args()
    rrd = args.rrd
    if rrd is None:
        from hamr_cosim.viz.demo import demo_recording

        rrd = demo_recording(Path(tempfile.mkdtemp(prefix="hamr-cosim-demo-")))
    print(json.dumps(screenshot(rrd, args.out, args.wait, args.size), indent=1))


if __name__ == "__main__":
    main()
