"""`--rerun serve --web` in a real browser: headless Chromium loads the web viewer, and the
layout it shows is flightrl's blueprint, not Rerun's automatic grid.

Skipped unless a Chromium binary is on PATH (Debian: ``apt-get install chromium``). The page is
driven over the Chrome DevTools Protocol with a small websocket client (no extra packages).
The viewer hands over the layout it shows as an .rbl file (``WebHandle.save_blueprint``), which
`read_rrd_info` reads back; its state names the recording on screen.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
import subprocess
import time
import urllib.request
from urllib.parse import urlparse

import numpy as np
import pytest

from flightrl.flightlog import FlightLog
from flightrl.viz.rerun import RerunSink, read_rrd_info, recording_id

CHROMIUM = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome",
                                            "google-chrome-stable") if shutil.which(b)), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs a Chromium binary on PATH")

LOAD_S = 150.0  # the Wasm viewer on a software rasteriser, on a loaded 2-core machine


class DevTools:
    """A Chrome DevTools Protocol session over a websocket (RFC 6455, text frames only)."""

    def __init__(self, ws_url: str) -> None:
        u = urlparse(ws_url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\n"
                           "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        buf = b""
        while b"\r\n\r\n" not in buf:
            buf += self.sock.recv(4096)
        head, self.buf = buf.split(b"\r\n\r\n", 1)
        assert b" 101 " in head.split(b"\r\n")[0], head
        self.id = 0

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise EOFError("DevTools connection closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _frame(self) -> bytes:
        data = b""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n = int.from_bytes(self._read(2), "big")
            elif n == 127:
                n = int.from_bytes(self._read(8), "big")
            data += self._read(n)
            if b0 & 0x80:
                return data

    def call(self, method: str, **params) -> dict:
        self.id += 1
        payload = json.dumps({"id": self.id, "method": method, "params": params}).encode()
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                bytes([0x80 | 126]) + n.to_bytes(2, "big") if n < 1 << 16 else
                                bytes([0x80 | 127]) + n.to_bytes(8, "big"))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
        while True:
            msg = json.loads(self._frame())
            if msg.get("id") == self.id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def js(self, expression: str):
        out = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return out.get("result", {}).get("value")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _flip(n: int = 200) -> FlightLog:
    t = np.arange(n) * 0.01
    s = np.clip(t - 0.5, 0.0, 1.0)
    th = 2 * np.pi * (10 * s**3 - 15 * s**4 + 6 * s**5)
    quat = np.column_stack([np.cos(th / 2), 0 * t, np.sin(th / 2), 0 * t])
    z3 = np.zeros((n, 3))
    pos = np.column_stack([0 * t, 0 * t, -0.3 * s])
    return FlightLog(t=t, pos=pos, vel=np.gradient(pos, t, axis=0), quat=quat, rates=z3,
                     action=np.zeros((n, 4)), reward=np.ones(n), ref_pos=z3, ref_vel=z3,
                     ref_quat=quat, ref_rates=z3, aircraft="quadrotor",
                     manoeuvre="flip:n=1,flip_time=1,hold=0.5", truncated=True,
                     action_names=["m1", "m2", "m3", "m4"])


# The active blueprint as base64 (null until the viewer is up), and the viewer state as text.
_SAVE_BLUEPRINT = """(() => { const h = window._handle; if (!h || !h.save_blueprint) return null;
  let b; try { b = h.save_blueprint(); } catch (e) { return null; }
  let s = ''; for (let i = 0; i < b.length; i += 8192) s += String.fromCharCode(...b.subarray(i, i + 8192));
  return btoa(s); })()"""
_STATE = """(() => { try { const b = window._handle.viewer_state(); let s = '';
  for (let i = 0; i < b.length; i += 8192) s += String.fromCharCode(...b.subarray(i, i + 8192));
  return s; } catch (e) { return ''; } })()"""


def test_web_viewer_shows_the_blueprint_and_only_the_episode(tmp_path):
    sink = RerunSink("serve", grpc_port=0, web=True, web_port=_free_port(), memory_limit="64MiB")
    browser = None
    try:
        sink.log_episode(_flip(), "pid_quadrotor_flip_seed0")
        sink.flush()
        browser = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--window-size=1600,1000",
             "--remote-debugging-port=0", "--remote-debugging-address=127.0.0.1",
             f"--user-data-dir={tmp_path / 'profile'}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        port = None
        deadline = time.monotonic() + 60
        while port is None and time.monotonic() < deadline:
            line = browser.stderr.readline()
            m = re.search(r"ws://127\.0\.0\.1:(\d+)/", line)
            port = int(m.group(1)) if m else None
            if not line and browser.poll() is not None:
                pytest.fail(f"chromium exited with {browser.returncode}")
        assert port, "chromium did not open its DevTools port"
        pages = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list").read())
        dev = DevTools(next(p for p in pages if p["type"] == "page")["webSocketDebuggerUrl"])
        dev.call("Page.enable")
        dev.call("Page.navigate", url=sink.web_url)
        info, deadline = None, time.monotonic() + LOAD_S
        while time.monotonic() < deadline:
            time.sleep(2.0)
            data = dev.js(_SAVE_BLUEPRINT)
            if not data:
                continue
            rbl = tmp_path / "active.rbl"
            rbl.write_bytes(base64.b64decode(data))
            try:
                info = read_rrd_info(rbl)
            except ValueError:
                continue
            if "attitude error and tilt (deg)" in info["view_names"]:
                break
        shot = dev.call("Page.captureScreenshot", format="png")
        (tmp_path / "viewer.png").write_bytes(base64.b64decode(shot["data"]))
        assert info is not None, "the web viewer never came up"
        names = info["view_names"]
        assert names.get("attitude error and tilt (deg)") == ("TimeSeries", "/plots/attitude"), (
            f"the viewer shows {sorted(names)}, not flightrl's layout (screenshot {tmp_path})")
        assert names.get("scene (ENU)") == ("3D", "/world")
        assert "roll, pitch, yaw (deg)" not in names  # a flip: no Euler angles
        assert info["panels"].get("time_panel") == "collapsed"
        state = dev.js(_STATE) or ""
        assert recording_id("pid_quadrotor_flip_seed0") in state  # the episode is on screen
        assert recording_id("server") not in state  # no empty recording of the server's
    finally:
        if browser is not None:
            browser.terminate()
            try:
                browser.wait(10)
            except subprocess.TimeoutExpired:
                browser.kill()
        sink.close()
