"""Load test of ``deeppruner serve``: N concurrent clients on 127.0.0.1 for T seconds.

Starts ``python -m deeppruner serve`` on a free local port (or uses ``--url`` of a running one;
only 127.0.0.1/localhost is allowed), posts the same HxW stereo pair (a crop of the demo pair)
to ``/v1/disparity`` from ``--clients`` threads until ``--seconds`` have passed, and prints
throughput, p50/p99 latency of the successful requests, the error counts by status and the
server's resident memory (VmRSS) before and after.

    python benchmarks/serve_load.py --clients 4 --seconds 60 --height 256 --width 512
"""

from __future__ import annotations

import argparse
import http.client
import io
import json
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from collections import Counter
from pathlib import Path

import numpy as np
from PIL import Image

ASSETS = Path(__file__).resolve().parents[1] / "src" / "deeppruner" / "assets"


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _pair_body(height: int, width: int) -> tuple[bytes, str]:
    boundary = "deeppruner-load-boundary"
    parts = []
    for side in ("left", "right"):
        img = Image.open(ASSETS / f"demo_{side}.png").convert("RGB")
        img = img.resize((max(width, img.width), max(height, img.height))).crop((0, 0, width, height))
        buf = io.BytesIO()
        img.save(buf, format="PNG")
        parts.append(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{side}\"; "
                     f"filename=\"load_{side}.png\"\r\nContent-Type: image/png\r\n\r\n".encode()
                     + buf.getvalue() + b"\r\n")
    return b"".join(parts) + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the run (at most 600)")
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--max-queue", type=int, default=4, help="server's --max-queue (own server only)")
    ap.add_argument("--url", default=None, help="a running server, e.g. http://127.0.0.1:8000")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    if not 0 < args.seconds <= 600 or not 0 < args.clients <= 64:
        ap.error("--seconds must be in (0, 600] and --clients in 1..64")
    proc = None
    if args.url is None:
        port = _free_port()
        proc = subprocess.Popen([sys.executable, "-m", "deeppruner", "serve", "--port", str(port),
                                 "--max-queue", str(args.max_queue)])
        url = f"http://127.0.0.1:{port}"
    else:
        url = args.url
    parsed = urllib.parse.urlparse(url)
    if parsed.hostname not in ("127.0.0.1", "localhost"):
        ap.error("--url: only a server on 127.0.0.1 may be load-tested")
    host, port = parsed.hostname, parsed.port or 80
    try:
        deadline = time.time() + 180
        while True:
            try:
                c = http.client.HTTPConnection(host, port, timeout=2)
                c.request("GET", "/healthz")
                if c.getresponse().status == 200:
                    break
            except OSError:
                if time.time() > deadline:
                    raise SystemExit("server did not start")
                time.sleep(0.3)
        body, ctype = _pair_body(args.height, args.width)
        # One warm-up request (first-call allocations), not counted.
        c = http.client.HTTPConnection(host, port, timeout=600)
        c.request("POST", "/v1/disparity", body=body, headers={"Content-Type": ctype})
        assert c.getresponse().read() and True
        rss_before = _rss_mib(proc.pid) if proc else float("nan")
        latencies: list[float] = []
        statuses: Counter[str] = Counter()
        lock = threading.Lock()
        stop_at = time.perf_counter() + args.seconds

        def client() -> None:
            conn = http.client.HTTPConnection(host, port, timeout=600)
            while time.perf_counter() < stop_at:
                t0 = time.perf_counter()
                try:
                    conn.request("POST", "/v1/disparity", body=body, headers={"Content-Type": ctype})
                    resp = conn.getresponse()
                    resp.read()
                    status = str(resp.status)
                    if resp.status == 503:
                        time.sleep(float(resp.getheader("Retry-After", "1")))
                except OSError as exc:
                    status = type(exc).__name__
                    conn = http.client.HTTPConnection(host, port, timeout=600)
                dt = time.perf_counter() - t0
                with lock:
                    statuses[status] += 1
                    if status == "200":
                        latencies.append(dt)

        start = time.perf_counter()
        threads = [threading.Thread(target=client) for _ in range(args.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        elapsed = time.perf_counter() - start
        rss_after = _rss_mib(proc.pid) if proc else float("nan")
        lat = np.array(latencies)
        result = {
            "clients": args.clients, "seconds": round(elapsed, 1), "size": f"{args.height}x{args.width}",
            "ok": len(latencies), "throughput_per_s": round(len(latencies) / elapsed, 3),
            "p50_s": round(float(np.percentile(lat, 50)), 3) if len(lat) else None,
            "p99_s": round(float(np.percentile(lat, 99)), 3) if len(lat) else None,
            "errors": {k: v for k, v in statuses.items() if k != "200"},
            "rss_mib_before": round(rss_before, 1), "rss_mib_after": round(rss_after, 1),
        }
        print(json.dumps(result, indent=2))
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        return 0
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(15)


if __name__ == "__main__":
    sys.exit(main())
