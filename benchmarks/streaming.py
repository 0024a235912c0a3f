"""The cost of live output (VMC over OSC/UDP, the viewer's WebSocket) per frame and person, and the latency from
frame read to message sent, on synthetic scenes tracked on the CPU.

The cost is measured end to end: the same scene tracked with no output, with VMC, with the WebSocket (a client
connected) and with both, runs alternated in one process (best of ``repeat`` each); the added ms per frame divided
by the persons is the figure. What ``send()`` itself takes in the tracking loop is printed beside it (the rest is
the receivers' processes competing for the cores, and the caches).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np

from wtrack import live
from wtrack.config import TrackerConfig
from wtrack.pipeline import Outputs, run
from wtrack.synth import PersonSpec, make_scene
from wtrack.tracker import Tracker

from .common import device_name


def _people(n: int) -> list[PersonSpec]:
    return [PersonSpec(1.6 + 0.03 * i, (-2.5 + 0.7 * i, 4.0 + 0.5 * (i % 3)), (-2.0 + 0.7 * i, 4.5 + 0.5 * (i % 3)),
                       motion="walk", phase=0.4 * i) for i in range(n)]  # fmt: skip


def bench_streaming(persons: list[int], frames: int = 90, repeat: int = 5) -> list[dict]:
    """Per persons count: ms per frame without output, with VMC, with the WebSocket, with both; latencies."""
    print(f"live output on {device_name('cpu')}, tracking on the CPU, {frames} frames per scene, best of {repeat}")
    print("persons | ms/frame: none / VMC / WebSocket / both | added per person: VMC / WS / both | "
          "send() in the loop VMC / WS | latency read->sent VMC / WS median (p95) ms")  # fmt: skip
    return [_one(n, frames, repeat) for n in persons]


class _Timed:
    """An output whose ``send()`` time in the loop is recorded."""

    def __init__(self, target, times: list) -> None:
        self.target, self.times = target, times

    def send(self, index, states, camera, t_read) -> None:
        t = time.perf_counter()
        self.target.send(index, states, camera, t_read)
        self.times.append((time.perf_counter() - t) * 1e3)

    def close(self) -> None:
        self.target.close()


def _track(scene, outputs: str, n: int, stats: dict) -> float:
    """ms per frame tracking ``scene`` with ``outputs`` ('' / 'v' / 'w' / 'vw') on, receivers connected."""
    tracker = Tracker(scene.camera, TrackerConfig(), layout="body25")
    streams, closers = [], []
    if "v" in outputs:
        # Receivers in another process that only count datagrams: a receiver thread here would compete with the
        # sender for the interpreter lock, and a parsing one would bill its own work to it.
        base = _free_udp_base(n)
        counter = subprocess.Popen([sys.executable, "-c", UDP_COUNTER, str(base), str(n)], stdin=subprocess.PIPE,
                                   stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert counter.stdout.readline().strip() == "ready"
        vmc = live.vmc_sender(tracker.skeleton, 30.0, f"127.0.0.1:{base}", people=n)
        streams.append(_Timed(vmc, stats.setdefault("vmc_send_ms", [])))

        def count() -> None:
            out, _ = counter.communicate("", timeout=30)
            stats["vmc_received"] = int(out.split()[-1])

        closers.append(count)
        stats["vmc"] = vmc
    if "w" in outputs:
        server = live.live_server(tracker.skeleton, tracker.camera, 30.0, "127.0.0.1:0")
        # The page's side in another process, as a browser is: a client in this one would bill its parsing here.
        client = subprocess.Popen([sys.executable, "-c", WS_CLIENT, f"ws://127.0.0.1:{server.port}/stream"],
                                  stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert client.stdout.readline().strip() == "hello"
        streams.append(_Timed(server, stats.setdefault("ws_send_ms", [])))

        def finish() -> None:
            out, _ = client.communicate(timeout=30)
            stats["ws_received"] = int(out.split()[-1])

        closers.append(finish)
        stats["ws"] = server
    t0 = time.perf_counter()
    run(tracker, ((d, None, None) for d in scene.frames), 30.0, Outputs(), progress=False, streams=streams)
    ms = (time.perf_counter() - t0) * 1e3 / len(scene.frames)
    time.sleep(0.1)
    for c in closers:
        c()
    return ms


UDP_COUNTER = """
import socket, sys, threading, time
base, n = int(sys.argv[1]), int(sys.argv[2])
socks = []
for k in range(n):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.bind(("127.0.0.1", base + k))
    s.settimeout(0.2)
    socks.append(s)
count = [0]
done = threading.Event()
def drain(s):
    while not done.is_set():
        try:
            s.recv(65536)
            count[0] += 1
        except socket.timeout:
            pass
threads = [threading.Thread(target=drain, args=(s,)) for s in socks]
for t in threads:
    t.start()
print("ready", flush=True)
sys.stdin.read()
time.sleep(0.3)
done.set()
for t in threads:
    t.join()
print(count[0])
"""


WS_CLIENT = """
import sys
from websockets.sync.client import connect
n = 0
with connect(sys.argv[1]) as ws:
    ws.recv(timeout=30)
    print("hello", flush=True)
    try:
        while True:
            ws.recv(timeout=30)
            n += 1
    except Exception:
        pass
print(n)
"""


def _one(n: int, frames: int, repeat: int) -> dict:
    """One scene of ``n`` people; prints and returns its row."""
    scene = make_scene(_people(n), frames, layout="body25", fps=30.0, noise_px=1.0, seed=2)
    Tracker(scene.camera, TrackerConfig(), layout="body25").update(scene.frames[0])  # compile outside the timings
    best = {k: np.inf for k in ("", "v", "w", "vw")}
    stats: dict = {}
    for _ in range(repeat):
        for mode in best:
            stats = {} if mode == "vw" else stats
            best[mode] = min(best[mode], _track(scene, mode, n, stats if mode == "vw" else {}))
    base = best[""]
    added = {k: (best[k] - base) / n for k in ("v", "w", "vw")}
    vmc, server = stats["vmc"], stats["ws"]
    lat_v = np.percentile(vmc.latency_ms, [50, 95])
    lat_w = np.percentile(list(server.latency_ms), [50, 95])
    send_v, send_w = float(np.median(stats["vmc_send_ms"])), float(np.median(stats["ws_send_ms"]))
    row = {"persons": n, "ms_per_frame": {k or "none": v for k, v in best.items()}, "added_per_person_ms": added,
           "send_ms": {"vmc": send_v, "ws": send_w}, "latency_vmc_ms": lat_v.tolist(),
           "latency_ws_ms": lat_w.tolist(), "vmc_sent": vmc.sent, "vmc_received": stats.get("vmc_received", 0),
           "vmc_dropped": vmc.dropped, "ws_received": stats.get("ws_received", 0),
           "ws_dropped": server.dropped}  # fmt: skip
    print(f"{n:7d} | {base:.2f} / {best['v']:.2f} / {best['w']:.2f} / {best['vw']:.2f} | "
          f"{added['v']:.3f} / {added['w']:.3f} / {added['vw']:.3f} | {send_v:.3f} / {send_w:.3f} | "
          f"{lat_v[0]:.1f} ({lat_v[1]:.1f}) / {lat_w[0]:.1f} ({lat_w[1]:.1f})   [VMC {vmc.sent} sent, "
          f"{row['vmc_received']} received, {vmc.dropped} dropped; WS {row['ws_received']} received, "
          f"{server.dropped} dropped]")  # fmt: skip
    return row


def _free_udp_base(n: int) -> int:
    """A port with ``n`` consecutive free UDP ports from it (slot k of the sender goes to port + k)."""
    rng = np.random.default_rng()
    for _ in range(200):
        base, made = int(rng.integers(20000, 60000)), []
        try:
            for k in range(n):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                made.append(sock)
                sock.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for m in made:
                m.close()
    raise RuntimeError("no run of free UDP ports")
