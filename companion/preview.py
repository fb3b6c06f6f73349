"""``run --preview 127.0.0.1:8080``: a read-only page to set up the camera in the field.

``/`` is a small page with the annotated frame (an MJPEG stream, ``/stream.mjpg``) and the
live errors, state and rates (``/status.json``, polled twice a second). There are no
control endpoints. It binds to 127.0.0.1 unless another host is given (``0.0.0.0`` to
reach it from a phone on the boat's network).

It can never slow the guidance loop: the loop only hands over references to its newest
frame and results (:meth:`Preview.publish`, no copy, no encoding); the server's own
threads draw and encode when a browser asks, and frames published in between are simply
dropped.
"""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import cv2
import numpy as np

PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">
<title>paddypilot preview</title>
<style>body{font-family:sans-serif;margin:0.5em;background:#111;color:#eee}
img{width:100%;max-width:960px;display:block}td{padding:0 0.8em 0 0}
.v{font-weight:bold;font-variant-numeric:tabular-nums}</style></head>
<body><img id="stream" src="/stream.mjpg" alt="camera">
<table>
<tr><td>state</td><td class="v" id="state">-</td><td>rows</td><td class="v" id="rows">-</td></tr>
<tr><td>cross-track</td><td class="v" id="xte">-</td>
<td>heading</td><td class="v" id="hdg">-</td></tr>
<tr><td>confidence</td><td class="v" id="conf">-</td>
<td>speed</td><td class="v" id="speed">-</td></tr>
<tr><td>frames</td><td class="v" id="frames">-</td><td>fps</td><td class="v" id="fps">-</td></tr>
<tr><td>link</td><td class="v" id="link">-</td><td>stream</td><td class="v" id="img">-</td></tr>
<tr><td>lane</td><td class="v" id="lane" colspan="3">-</td></tr>
</table>
<script>
function fmt(v, d, unit) { return v === null ? "-" : v.toFixed(d) + unit; }
async function poll() {
  try {
    const s = await (await fetch("/status.json", {cache: "no-store"})).json();
    document.getElementById("state").textContent = s.rows_state;
    document.getElementById("rows").textContent = s.rows;
    document.getElementById("xte").textContent = fmt(s.xte_cm, 1, " cm");
    document.getElementById("hdg").textContent = fmt(s.heading_err_deg, 1, " deg");
    document.getElementById("conf").textContent = fmt(s.confidence, 2, "");
    document.getElementById("speed").textContent = fmt(s.speed_m_s, 2, " m/s");
    document.getElementById("frames").textContent = s.frames;
    document.getElementById("fps").textContent = fmt(s.fps, 1, "");
    document.getElementById("link").textContent = s.link;
    document.getElementById("lane").textContent = s.lane ? s.lane + " " + s.phase : "-";
  } catch (e) {}
  const img = document.getElementById("stream");
  document.getElementById("img").textContent =
      img.naturalWidth ? img.naturalWidth + "x" + img.naturalHeight : "waiting";
}
setInterval(poll, 500); poll();
</script></body></html>
"""


class Preview:
    """The preview server; :meth:`publish` from the loop, read from browsers."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, max_fps: float = 10.0
                 ) -> None:
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._latest: tuple[np.ndarray, Any, Any, dict[str, Any]] | None = None
        self._seq = 0
        self.max_fps = max_fps
        self.published = 0
        self.served_frames = 0
        preview = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *_: object) -> None:  # quiet: the journal is for the loop
                pass

            def do_GET(self) -> None:
                if self.path in ("/", "/index.html"):
                    self._send(200, "text/html; charset=utf-8", PAGE.encode())
                elif self.path.startswith("/status.json"):
                    self._send(200, "application/json", json.dumps(preview.status()).encode())
                elif self.path.startswith("/stream.mjpg"):
                    preview._stream(self)
                else:
                    self._send(404, "text/plain", b"not found")

            def _send(self, code: int, ctype: str, body: bytes) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

        self.server = ThreadingHTTPServer((host, port), Handler)
        self.server.daemon_threads = True
        self.address = self.server.server_address
        self._thread = threading.Thread(target=self.server.serve_forever, name="preview",
                                        daemon=True)
        self._thread.start()

    # -- the loop's side ---------------------------------------------------------------------
    def publish(self, image: np.ndarray, det: Any, out: Any, status: dict[str, Any]) -> None:
        """Hand over the newest frame and results: references only, O(1)."""
        with self._lock:
            self._latest = (image, det, out, status)
            self._seq += 1
            self.published += 1

    # -- the browsers' side -----------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        with self._lock:
            latest = self._latest
        if latest is None:
            return {"rows_state": "no frame yet", "rows": 0, "xte_cm": None,
                    "heading_err_deg": None, "confidence": None, "speed_m_s": None,
                    "frames": 0, "fps": None, "link": "-"}
        _, det, out, st = latest
        est = out.estimate
        return {"rows_state": est.state.value, "rows": len(det.rows) if det else 0,
                "xte_cm": None if est.xte_m is None else est.xte_m * 100,
                "heading_err_deg": est.heading_err_deg, "confidence": est.confidence,
                "speed_m_s": out.command.speed_m_s, **st}

    def _jpeg(self, last_seq: int) -> tuple[int, bytes] | None:
        """The newest frame as (seq, JPEG bytes); None when there is none newer than
        ``last_seq`` (a stream waiting for the loop must not re-encode the same frame)."""
        from paddypilot.companion.record import annotate

        with self._lock:
            latest, seq = self._latest, self._seq
        if latest is None or seq == last_seq:
            return None
        image, det, out, st = latest
        pic = annotate(image, det, out, st.get("link", ""), st.get("lane")) \
            if det is not None else image
        ok, buf = cv2.imencode(".jpg", pic, [cv2.IMWRITE_JPEG_QUALITY, 75])
        return (seq, buf.tobytes()) if ok else None

    def _stream(self, handler: BaseHTTPRequestHandler) -> None:
        handler.send_response(200)
        handler.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        handler.send_header("Cache-Control", "no-store")
        handler.end_headers()
        last = -1
        try:
            # Until close(): a handler left running at interpreter exit could be stopped
            # inside OpenCV's encoder, which aborts the process.
            while not self._closing.is_set():
                got = self._jpeg(last)
                if got is None:
                    time.sleep(0.02)
                    continue
                last, jpg = got
                handler.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                    + str(len(jpg)).encode() + b"\r\n\r\n" + jpg + b"\r\n")
                self.served_frames += 1
                time.sleep(1.0 / self.max_fps)
        except (BrokenPipeError, ConnectionResetError, OSError):
            return  # the browser went away

    def close(self) -> None:
        self._closing.set()  # ends the streams too, not only the accepting loop
        self.server.shutdown()
        self.server.server_close()


def parse_address(text: str) -> tuple[str, int]:
    """``"127.0.0.1:8080"``, ``":8080"`` or ``"8080"`` -> (host, port); local by default."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--preview takes HOST:PORT, got {text!r}") from None
    return (host or "127.0.0.1"), p
