"""The daemon's CPU per message received: a recorded fleet's telemetry fed again to a fresh
daemon in this process, on a hand-advanced clock, with no sockets.

The packets of a daemon log's ``/telemetry/raw`` (one datagram each, as the mock fleet sends
them; record one with ``benchmarks/telemetry_rates.py --keep-logs DIR``) go, at their recorded
arrival times, through what the daemon runs for every datagram: the link's decoder and filter
(``MavlinkLink.feed_datagram``), then the runner's ``_on_received`` (the raw record to a real,
rotating MCAP log in a temporary directory, the supervisor, the actions it returns). The daemon's
settings are ``telemetry_rates.py``'s for ``--vehicles``/``--seed``/``--variant`` (its tasks, its
fleet, default rates). The runner ticks every ``--tick-s`` of recorded time; jobs are answered at
the next tick as a good vehicle would (a download: an empty mission; an upload: verified; a
command exchange: done), so the fleet gets through its startup read and is planned as in the
recorded run. What the daemon sends goes nowhere (the link is never opened).

Figures: CPU time (``time.process_time``) of each datagram's path, in total and per message type,
and of the ticks apart; ``--profile N`` prints cProfile's top ``N`` functions (cumulative) of the
datagrams' path only. Run each checkout's copy to compare (it imports the ``gcs_alloc`` of the
checkout it is in, as ``telemetry_rates.py`` does, and says which):

    PYTHONPATH=. python benchmarks/ingest_cpu.py --log DIR/off-0 --vehicles 30

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from telemetry_rates import daemon_settings, make_fleet

import gcs_alloc
from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.links.driver import VerifiedUpload
from gcs_alloc.links.endpoints import parse_connection_string
from gcs_alloc.links.mavlink_link import MavlinkLink
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import StreamLogReader
from gcs_alloc.mcaplog.rotating import RotatingLogWriter
from gcs_alloc.mission.client import ClearSucceeded, DownloadSucceeded, UploadSucceeded
from gcs_alloc.replay.pipeline import raw_packet
from gcs_alloc.supervisor import actions as act

_WALL0_S = 1_765_000_000.0
_PEER = ("127.0.0.1", 14540)


class _Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def _answer(job: act.JobAction) -> Any:
    """What a good vehicle makes of ``job`` (an empty mission held at first)."""
    if isinstance(job, act.Upload):
        up = UploadSucceeded(item_count=len(job.items), attempts=1, retries=0, duration_s=0.2)
        if not job.verify:
            return up
        down = DownloadSucceeded(items=tuple(job.items), attempts=1, retries=0, duration_s=0.1)
        return VerifiedUpload(upload=up, download=down, differences=(), verified=True)
    if isinstance(job, act.Download):
        return DownloadSucceeded(items=(), attempts=1, retries=0, duration_s=0.1)
    if isinstance(job, act.Clear):
        return ClearSucceeded(attempts=1, retries=0, duration_s=0.1)
    return None


def read_packets(log: Path) -> list[tuple[float, bytes, str]]:
    """(arrival s, datagram, message name) of every ``/telemetry/raw`` record of ``log`` (an
    MCAP file, or a directory of one run's parts, read in name order)."""
    files = sorted(log.glob("*.mcap")) if log.is_dir() else [log]
    out = []
    for f in files:
        for m in StreamLogReader(f, topics=[topics.RAW_TELEMETRY.name]):
            p = raw_packet(m.data)
            if p is not None:
                out.append((p.arrival_s, p.data, str(m.data.get("msg_name") or "?")))
    out.sort(key=lambda x: x[0])
    return out


def run(packets: list[tuple[float, bytes, str]], *, vehicles: int, seed: int, variant: str,
        tick_s: float, profile: cProfile.Profile | None,
        profile_ticks: cProfile.Profile | None = None) -> dict[str, Any]:
    clock = _Clock()
    t0 = packets[0][0]
    clock.now_s = t0
    fleet = make_fleet(vehicles, 14540, seed, 0.25, 0.2, 40.0, 0.1, 90.0, 40.0)
    with tempfile.TemporaryDirectory(prefix="ingest_cpu_") as tmp:
        settings = daemon_settings(variant, fleet, 14540, vehicles + 10, seed, Path(tmp), {})
        daemon = Daemon(settings, clock=clock, wall_clock=lambda: _WALL0_S + clock.now_s)
        daemon.engine.warm_up()
        link = MavlinkLink(parse_connection_string(settings.links[0]), source_system=246,
                           source_component=190, clock=clock,
                           allowed_system_ids=settings.fleet,
                           wall_clock=lambda: _WALL0_S + clock.now_s)
        writer = RotatingLogWriter(Path(tmp), "ingest", software_version=gcs_alloc.__version__,
                                   max_bytes=settings.log_max_bytes,
                                   max_age_s=settings.log_max_age_s)
        writer.start(now_s=clock.now_s)
        daemon._writer = writer
        writer.register_all(daemon._static_topics())
        daemon._registered.update(t.name for t in daemon._static_topics())
        jobs: list[act.JobAction] = []
        daemon._spawn = jobs.append  # type: ignore[method-assign]
        link.add_callback(lambda rec: daemon._on_received(0, rec))
        daemon._links.append(link)
        if hasattr(daemon, "_link_names"):
            daemon._link_names.append(str(link.endpoint))
        daemon.supervisor.started(settings.links, clock.now_s)
        daemon._apply()

        cpu_by_type: dict[str, float] = defaultdict(float)
        count_by_type: Counter[str] = Counter()
        tick_cpu = 0.0
        ticks = 0
        next_tick = t0
        pt = time.process_time
        for arrival, data, name in packets:
            while next_tick <= arrival:
                clock.now_s = next_tick
                if profile_ticks is not None:
                    profile_ticks.enable()
                c = pt()
                for job in jobs[:]:
                    jobs.remove(job)
                    if job.job in daemon.supervisor.running_jobs():
                        daemon.supervisor.job_done(job.job, _answer(job), clock.now_s)
                daemon._apply()
                daemon._tick()
                tick_cpu += pt() - c
                if profile_ticks is not None:
                    profile_ticks.disable()
                ticks += 1
                next_tick += tick_s
            clock.now_s = arrival
            if profile is not None:
                profile.enable()
            c = pt()
            link.feed_datagram(data, _PEER)
            cpu_by_type[name] += pt() - c
            if profile is not None:
                profile.disable()
            count_by_type[name] += 1
        writer.finish(now_s=clock.now_s)
        return {"cpu_by_type": dict(cpu_by_type), "count_by_type": dict(count_by_type),
                "tick_cpu": tick_cpu, "ticks": ticks, "span_s": packets[-1][0] - t0,
                "decisions": daemon.stats.decisions, "planned": len(daemon.engine.plan),
                "messages": daemon.stats.messages}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--log", type=Path, required=True,
                   help="a daemon log (MCAP) or a directory of its parts")
    p.add_argument("--vehicles", type=int, required=True, help="as recorded (telemetry_rates)")
    p.add_argument("--seed", type=int, default=0, help="as recorded")
    p.add_argument("--variant", default="off", choices=("off", "on"), help="as recorded")
    p.add_argument("--tick-s", type=float, default=0.1, help="the runner's tick")
    p.add_argument("--span-s", type=float, default=None,
                   help="only the datagrams of the recording's first SPAN_S seconds")
    p.add_argument("--repeat", type=int, default=1, help="runs (each a fresh daemon)")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="cProfile the datagrams' path (one more run) and print its top N")
    p.add_argument("--profile-ticks", action="store_true",
                   help="with --profile: the ticks' path instead of the datagrams'")
    args = p.parse_args(argv)
    packets = read_packets(args.log)
    if args.span_s is not None:
        packets = [p for p in packets if p[0] - packets[0][0] <= args.span_s]
    print(f"ingest_cpu: gcs_alloc from {Path(gcs_alloc.__file__).parent}; {len(packets)} "
          f"datagrams over {packets[-1][0] - packets[0][0]:.0f} s of {args.log}", flush=True)
    for k in range(args.repeat):
        r = run(packets, vehicles=args.vehicles, seed=args.seed, variant=args.variant,
                tick_s=args.tick_s, profile=None)
        total = sum(r["cpu_by_type"].values())
        n = sum(r["count_by_type"].values())
        print(f"run {k + 1}: {n} datagrams, {1e3 * total / n:.3f} ms CPU each "
              f"({n / total:.0f}/s on one core); ticks {r['ticks']}: "
              f"{1e3 * r['tick_cpu'] / r['ticks']:.2f} ms each; {r['decisions']} decisions, "
              f"{r['planned']} planned at the end", flush=True)
        for name, count in sorted(r["count_by_type"].items(), key=lambda kv: -kv[1]):
            cpu = r["cpu_by_type"][name]
            print(f"  {name:24s} {count:7d} ({count / r['span_s']:6.0f}/s)  "
                  f"{1e3 * cpu / count:.3f} ms each, {100 * cpu / total:4.1f} %")
    if args.profile:
        prof = cProfile.Profile()
        run(packets, vehicles=args.vehicles, seed=args.seed, variant=args.variant,
            tick_s=args.tick_s, profile=None if args.profile_ticks else prof,
            profile_ticks=prof if args.profile_ticks else None)
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(args.profile)
        print(out.getvalue())
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(args.profile)
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
