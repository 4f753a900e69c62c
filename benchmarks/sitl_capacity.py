"""How many mock vehicles one process emulates on one core while keeping its rates.

Each vehicle streams GLOBAL_POSITION_INT at 5 Hz and HEARTBEAT at 1 Hz (every other stream off).
The fleet runs in a child process pinned to one CPU; this process (pinned to another CPU when
there is one) receives and counts every datagram per vehicle from the MAVLink 2 header. A fleet
holds at most 255 vehicles (system ids are 8-bit), so N > 255 runs several fleets in the one
process, each behind its own router port. N "keeps its rates" when, over the measurement window,
the fleet-wide position and heartbeat rates are >= 97% of nominal, no vehicle falls below 90%
(less one message for the window's edges), and 99% of a vehicle's consecutive positions arrive
within 50 ms of 0.2 s apart (a saturated loop still sends, but late and in bursts).

Prints figures; asserts nothing about time. Usage:
    .venv/bin/python benchmarks/sitl_capacity.py [--window-s 4] [--counts 100,250,...]
"""

from __future__ import annotations

import argparse
import itertools
import math
import multiprocessing as mp
import os
import select
import socket
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

GPI, HEARTBEAT = 33, 0
RATES = {"GLOBAL_POSITION_INT": 5.0, "HEARTBEAT": 1.0, "GPS_RAW_INT": 0.0, "SYS_STATUS": 0.0,
         "ODOMETRY": 0.0, "ESTIMATOR_STATUS": 0.0, "MISSION_CURRENT": 0.0,
         "EXTENDED_SYS_STATE": 0.0}


def _child(n: int, ports: list[int], cpu: int | None, run_s: float, conn) -> None:  # type: ignore[no-untyped-def]
    from sitl_mock import Fleet, default_fleet

    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    fleets = []
    left = n
    for port in ports:
        k = min(255, left)
        left -= k
        fleets.append(Fleet.start(default_fleet(k, router_port=port, rates_hz=RATES, seed=port)))
    conn.send("started")
    c0 = time.process_time()
    w0 = time.monotonic()
    time.sleep(run_s)
    cpu_s = time.process_time() - c0
    wall_s = time.monotonic() - w0
    for f in fleets:
        f.stop()
    conn.send((cpu_s, wall_s))


def measure(n: int, window_s: float, warmup_s: float = 1.0) -> dict[str, float]:
    n_fleets = math.ceil(n / 255)
    socks = []
    for _ in range(n_fleets):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    cpus = sorted(os.sched_getaffinity(0))
    fleet_cpu = cpus[0]
    if len(cpus) > 1:
        os.sched_setaffinity(0, set(cpus[1:]))
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_child, args=(n, ports, fleet_cpu, warmup_s + window_s + 0.5, child))
    proc.start()
    parent.recv()
    counts: Counter[tuple[int, int, int]] = Counter()
    arrivals: dict[tuple[int, int], list[float]] = {}
    t_start = time.monotonic() + warmup_s
    t_end = t_start + window_s
    while (now := time.monotonic()) < t_end:
        r, _, _ = select.select(socks, [], [], min(0.05, t_end - now))
        counting = now >= t_start
        for s in r:
            while True:
                try:
                    data = s.recv(2048)
                except BlockingIOError:
                    break
                if counting and len(data) >= 10 and data[0] == 0xFD:
                    msgid = data[7] | (data[8] << 8) | (data[9] << 16)
                    counts[(s.fileno(), data[5], msgid)] += 1
                    if msgid == GPI:
                        arrivals.setdefault((s.fileno(), data[5]), []).append(now)
    cpu_s, wall_s = parent.recv()
    proc.join()
    keys = [(s.fileno(), k) for s, cnt in zip(socks, _split(n)) for k in range(1, cnt + 1)]
    for s in socks:
        s.close()
    os.sched_setaffinity(0, set(cpus))
    gpi = [counts[(fd, k, GPI)] / window_s for fd, k in keys]
    # How far apart consecutive positions of one vehicle arrive, against the nominal 0.2 s.
    dev = sorted(abs(b - a - 0.2) for ts in arrivals.values() for a, b in itertools.pairwise(ts))
    p99_dev_s = dev[int(0.99 * (len(dev) - 1))] if dev else math.inf
    hb = [counts[(fd, k, HEARTBEAT)] / window_s for fd, k in keys]
    return {"n": n, "window_s": window_s, "gpi_mean_hz": sum(gpi) / n, "gpi_min_hz": min(gpi),
            "hb_mean_hz": sum(hb) / n, "hb_min_hz": min(hb), "cpu_frac": cpu_s / wall_s,
            "p99_dev_s": p99_dev_s}


def _split(n: int) -> list[int]:
    out = []
    while n > 0:
        out.append(min(255, n))
        n -= out[-1]
    return out


def keeps_rates(r: dict[str, float]) -> bool:
    """Fleet-wide >= 97% of nominal; every vehicle >= 90% of nominal, less one message for the
    window's edges (a 4 s window holds 3 or 4 heartbeats of a vehicle keeping 1 Hz); and 99% of
    a vehicle's consecutive positions arrive within 50 ms of the nominal 0.2 s apart."""
    w = r["window_s"]
    slack_hz = 1.0 / w
    return (r["gpi_mean_hz"] >= 0.97 * 5 and r["hb_mean_hz"] >= 0.97 * 1
            and r["gpi_min_hz"] >= 0.9 * 5 - slack_hz and r["hb_min_hz"] >= 0.9 * 1 - slack_hz
            and r["p99_dev_s"] <= 0.05)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--window-s", type=float, default=4.0)
    p.add_argument("--counts", default="100,250,500,1000,1500,2000,2250,2500,2750,3000,3500")
    args = p.parse_args()
    print(f"sitl_capacity: 5 Hz GLOBAL_POSITION_INT + 1 Hz HEARTBEAT per vehicle, fleet on one CPU "
          f"(of {os.cpu_count()}), window {args.window_s} s")
    print(f"{'vehicles':>8} {'pos Hz mean':>11} {'pos Hz min':>10} {'hb Hz mean':>10} "
          f"{'hb Hz min':>9} {'p99 |dt-0.2s|':>13} {'fleet CPU':>9}  keeps rates")
    best = 0
    for n in (int(x) for x in args.counts.split(",")):
        r = measure(n, args.window_s)
        ok = keeps_rates(r)
        print(f"{n:>8} {r['gpi_mean_hz']:>11.2f} {r['gpi_min_hz']:>10.2f} {r['hb_mean_hz']:>10.2f} "
              f"{r['hb_min_hz']:>9.2f} {1000 * r['p99_dev_s']:>10.1f} ms {100 * r['cpu_frac']:>8.0f}%"
              f"  {'yes' if ok else 'NO'}",
              flush=True)
        if ok:
            best = n
        else:
            break
    print(f"capacity: {best} vehicles keep 5 Hz position + 1 Hz heartbeat in one process on one core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
