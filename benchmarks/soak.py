"""Soak: the daemon against 50 faulty mock vehicles for a long time; memory and descriptors.

The daemon and the mock fleet run in this one process (the fleet in its own thread), on loopback
UDP. Every link has loss, jitter, reordering, duplicates and corrupted bytes; one vehicle refuses
every mission and one answers slowly; every ``--churn-s`` one more vehicle goes silent for 20 s
and comes back, and the tasks move (as a SIGHUP reload would), so decisions and uploads keep
coming for the whole run instead of settling once.

Every ``--every-s`` seconds it prints the process's resident memory (VmRSS and RssAnon from
/proc/self/status: RSS minus RssAnon is mapped files, ~110 MiB of shared libraries), what glibc
malloc has in use and holds free (mallinfo2, all arenas), the blocks Python's allocator has out
(sys.getallocatedblocks), its open file descriptors (len(os.listdir('/proc/self/fd'))), the
Python objects the garbage collector tracks (frozen ones included), and the daemon's counters;
at the end the MCAP writer's chunk count and chunk-index bytes, what ``Daemon.decisions`` holds,
a table and the RSS growth over the second half of the run (what a leak would show; the first
half includes warm-up: imports, numba, first allocations, the decision history filling).

    python benchmarks/soak.py                 # 30 minutes
    python benchmarks/soak.py --minutes 5     # shorter
    python benchmarks/soak.py --minutes 9 --tracemalloc --warmup-s 150   # what grows, by site

``--tracemalloc [FRAMES]`` traces allocations (about 6 times slower, so the daemon falls
behind a 50-vehicle fleet: use ``--vehicles 25`` or fewer for realistic traffic), snapshots
after ``--warmup-s`` and at the end, and prints the allocation sites (allocating frame first)
that grew most, with bytes, counts and growth per hour, attributed to the daemon or the mock
fleet (which runs in this process) by the innermost frame in this repository; and the
gc-tracked objects by type at the same two moments. The ``--patch-*`` and
``--without-chunk-index-fix`` flags are measurement aids for comparing fixes, not settings.

Prints figures; asserts nothing; not run in CI. ``make bench`` runs every script here, so the
Makefile should leave this one out (it takes 30 minutes by default).
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import ctypes
import dataclasses
import functools
import gc
import linecache
import os
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mission.client import MissionProtocolConfig
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import UploadPolicy
from gcs_alloc.telemetry.propagate import PropagationConfig
from sitl_mock import (
    Flavour,
    Fleet,
    LinkFaults,
    MavMissionResult,
    VehicleFaults,
    default_fleet,
)

FAULTS = LinkFaults(loss_probability=0.1, jitter_s=0.2, reorder_probability=0.05,
                    reorder_delay_s=0.4, duplicate_probability=0.05, corrupt_probability=0.005)


def rss_kib() -> int:
    """VmRSS of this process, KiB."""
    return _status_kib("VmRSS:")


def rss_anon_kib() -> int:
    """RssAnon of this process (VmRSS without mapped files: the heap, pymalloc arenas), KiB."""
    return _status_kib("RssAnon:")


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field):
            return int(line.split()[1])
    return -1


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


def _load_mallinfo2() -> Any:
    try:
        fn = ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        return None  # not glibc >= 2.33
    fn.restype = _MallInfo2
    return fn


_MALLINFO2 = _load_mallinfo2()


def malloc_kib() -> tuple[int, int]:
    """glibc malloc, all arenas: (bytes in use incl. mmapped blocks, free bytes held), KiB.

    RSS minus what malloc has in use is what the allocator keeps (fragmentation, free lists)
    and what is not malloc at all (code, thread stacks, numba, pymalloc arenas are mmapped
    and counted in ``hblkhd`` only when large); (-1, -1) off glibc.
    """
    if _MALLINFO2 is None:
        return -1, -1
    m = _MALLINFO2()
    return (m.uordblks + m.hblkhd) // 1024, m.fordblks // 1024


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


REPO = Path(__file__).resolve().parents[1]


def gc_tracked_objects() -> int:
    """Objects the cyclic collector tracks, including those ``gc.freeze()`` moved out of its
    reach (the daemon freezes its heap after start-up and after its first decision)."""
    return len(gc.get_objects()) + gc.get_freeze_count()


def gc_type_counts() -> collections.Counter[str]:
    """How many gc-tracked objects of each type (module-qualified name) there are now.

    Frozen objects (``gc.freeze()``) are not seen: compare two moments after the last freeze.
    """
    counts: collections.Counter[str] = collections.Counter()
    for o in gc.get_objects():
        t = type(o)
        counts[f"{t.__module__}.{t.__qualname__}"] += 1
    return counts


@functools.cache
def _repo_relative(filename: str) -> str | None:
    """``filename`` relative to the repository, or None outside it."""
    try:
        return str(Path(filename).resolve().relative_to(REPO))
    except ValueError:
        return None


def _owner(tb: tracemalloc.Traceback) -> str:
    """``daemon`` / ``mock`` / ``other``: who a traceback's allocation is made for.

    The innermost frame in this repository decides: under ``sitl_mock/`` it is the mock fleet
    (which runs in this process), under ``gcs_alloc/`` the daemon; no frame of ours: ``other``
    (the interpreter, asyncio internals reached from neither).
    """
    for frame in reversed(tb):  # a Traceback runs oldest frame first: start at the newest
        rel = _repo_relative(frame.filename)
        if rel is None:
            continue
        if rel.startswith("sitl_mock/"):
            return "mock"
        if rel.startswith("gcs_alloc/"):
            return "daemon"
    return "other"


_TM_FILTERS = (
    tracemalloc.Filter(False, tracemalloc.__file__),
    tracemalloc.Filter(False, linecache.__file__),
    tracemalloc.Filter(False, "<frozen importlib._bootstrap>"),
    tracemalloc.Filter(False, "<frozen importlib._bootstrap_external>"),
    tracemalloc.Filter(False, "<unknown>"),
)


class MemoryProbe:
    """``--tracemalloc``: a snapshot after warm-up and one at the end, and what grew in between.

    Also counts gc-tracked objects per type at the same two moments.
    """

    def __init__(self, *, frames: int, warmup_s: float, top: int) -> None:
        self.frames = frames
        self.warmup_s = warmup_s
        self.top = top
        self.first: tracemalloc.Snapshot | None = None
        self.first_t_s = 0.0
        self.first_types: collections.Counter[str] = collections.Counter()

    def start(self) -> None:
        tracemalloc.start(self.frames)

    @staticmethod
    def traced_kib() -> int:
        return tracemalloc.get_traced_memory()[0] // 1024

    def maybe_first(self, t_s: float) -> None:
        if self.first is None and t_s >= self.warmup_s:
            gc.collect()
            self.first = tracemalloc.take_snapshot().filter_traces(_TM_FILTERS)
            self.first_t_s = t_s
            self.first_types = gc_type_counts()
            print(f"# tracemalloc: first snapshot at t={t_s:.0f} s, traced "
                  f"{self.traced_kib() / 1024:.1f} MiB", flush=True)

    def report(self, t_s: float) -> None:
        if self.first is None:
            print("# tracemalloc: the run ended before the warm-up snapshot")
            return
        gc.collect()
        last = tracemalloc.take_snapshot().filter_traces(_TM_FILTERS)
        types = gc_type_counts()
        hours = max(t_s - self.first_t_s, 1e-9) / 3600.0
        stats = last.compare_to(self.first, "traceback")
        grown = sorted(stats, key=lambda s: s.size_diff, reverse=True)
        total = sum(s.size_diff for s in stats)
        by_owner: collections.Counter[str] = collections.Counter()
        for s in stats:
            by_owner[_owner(s.traceback)] += s.size_diff
        print()
        print(f"## tracemalloc: t={self.first_t_s:.0f} s -> {t_s:.0f} s "
              f"({hours * 60:.1f} min); traced total {total / 2**20:+.2f} MiB "
              f"({total / 2**20 / hours:+.1f} MiB/h)")
        print("by owner (innermost repo frame): " + ", ".join(
            f"{k} {v / 2**20:+.2f} MiB ({v / 2**20 / hours:+.1f} MiB/h)"
            for k, v in by_owner.most_common()))
        print()
        print("| # | size diff (KiB) | KiB/h | count diff | size now (KiB) | owner | site "
              "(innermost first) |")
        print("|---|---|---|---|---|---|---|")
        for i, s in enumerate(grown[:self.top], 1):
            frames = []
            for fr in reversed(s.traceback):  # the allocating frame first
                name = _repo_relative(fr.filename) or "/".join(Path(fr.filename).parts[-2:])
                frames.append(f"{name}:{fr.lineno}")
                if len(frames) >= 6:
                    break
            print(f"| {i} | {s.size_diff / 1024:+.1f} | {s.size_diff / 1024 / hours:+.0f} | "
                  f"{s.count_diff:+d} | {s.size / 1024:.1f} | {_owner(s.traceback)} | "
                  f"{' < '.join(frames)} |")
        print()
        print(f"## gc-tracked objects by type: t={self.first_t_s:.0f} s -> {t_s:.0f} s "
              f"({sum(self.first_types.values())} -> {sum(types.values())})")
        print("| type | before | after | diff |")
        print("|---|---|---|---|")
        diff = types.copy()
        diff.subtract(self.first_types)
        for name, d in sorted(diff.items(), key=lambda kv: -abs(kv[1]))[:self.top]:
            if d == 0:
                break
            print(f"| {name} | {self.first_types.get(name, 0)} | {types.get(name, 0)} | {d:+d} |")


def deep_size(obj: Any) -> int:
    """Bytes of ``obj`` and everything it alone reaches (sys.getsizeof over gc referents).

    Stops at modules, types, functions and other shared objects, so a decision's size does not
    include numpy or the class objects.
    """
    import types

    shared = (type, types.ModuleType, types.FunctionType, types.BuiltinFunctionType,
              types.MethodType, types.CodeType)
    seen: set[int] = set()
    stack = [obj]
    total = 0
    while stack:
        o = stack.pop()
        if id(o) in seen or isinstance(o, shared):
            continue
        seen.add(id(o))
        total += sys.getsizeof(o)
        stack.extend(gc.get_referents(o))
    return total


def writer_figures(daemon: Any) -> str:
    """The MCAP part being written: chunks and bytes held for its summary's chunk index."""
    part = getattr(getattr(daemon, "_writer", None), "_part", None)
    if part is None:
        return "mcap writer: (finished)"
    chunks = getattr(part, "chunks_written", None)
    held = getattr(part, "chunk_index_bytes", None)
    flushes = getattr(part, "flush_count", None)
    if chunks is None:
        inner = getattr(part, "_writer", None)
        lst = getattr(inner, "_Writer__chunk_indices", None)
        chunks = len(lst) if lst is not None else None
        held = deep_size(lst) if lst is not None else None
        return (f"mcap writer: {flushes} flushes, {chunks} chunks; chunk indexes held as "
                f"ChunkIndex objects: {held} B")
    return (f"mcap writer: {flushes} flushes, {chunks} chunks; chunk index held packed: "
            f"{held} B ({(held or 0) / max(chunks or 1, 1):.0f} B/chunk)")


class _SlimHistory(collections.deque):  # type: ignore[type-arg]
    """``--patch-slim-decisions``: Daemon.decisions keeping EngineDecisions without the core's
    Decision, the Problem and the solved vehicles/tasks (what the proposed runner.py diff does)."""

    def append(self, d: Any) -> None:
        super().append(dataclasses.replace(d, decision=None, problem=None, solved_vehicles=(),
                                           solved_tasks=()))


def free_udp_base(count: int, seed: int) -> int:
    import socket

    rng = np.random.default_rng(seed)
    for _ in range(200):
        base = int(rng.integers(20000, 60000 - count))
        socks = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError("no free UDP port range")


def make_fleet(n: int, seed: int) -> Any:
    cfg = default_fleet(n, base_port=free_udp_base(n, seed), boot_time_s=0.5, spacing_m=15.0,
                        seed=seed, item_timeout_s=0.6,
                        faults=VehicleFaults(uplink=FAULTS, downlink=FAULTS))
    special = {3: {"mission_reject": MavMissionResult.DENIED},
               5: {"response_delay_s": 0.4}}
    vehicles = []
    for v in cfg.vehicles:
        faults = dataclasses.replace(v.faults, **special.get(v.system_id, {}))
        v = dataclasses.replace(v, faults=faults)
        if v.system_id % 3 == 0:
            v = dataclasses.replace(v, flavour=Flavour.ARDUPILOT)
        vehicles.append(v)
    return dataclasses.replace(cfg, vehicles=tuple(vehicles))


def make_tasks(home: Any, n: int, rng: np.random.Generator) -> tuple[GeoTask, ...]:
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_msl_m)
    out = []
    for k, (e, north) in enumerate(rng.uniform(-150, 150, (n, 2))):
        lat, lon, _ = frame.to_geodetic(np.array([e, north, 0.0]))
        out.append(GeoTask(id=f"T{k + 1}", name=f"task {k + 1}", lat_deg=float(lat),
                           lon_deg=float(lon), alt_rel_m=10.0))
    return tuple(out)


async def soak(args: argparse.Namespace, fleet: Fleet, cfg: Any, log_dir: Path,
               probe: MemoryProbe | None = None) -> list[dict[str, Any]]:
    rng = np.random.default_rng(args.seed)
    home = cfg.home
    tasks = make_tasks(home, args.tasks, rng)
    settings = DaemonSettings(
        links=tuple(f"udpin:127.0.0.1:{cfg.port_of(v.system_id)}" for v in cfg.vehicles),
        tasks=tasks, log_dir=log_dir, origin=(home.lat_deg, home.lon_deg, home.alt_msl_m),
        fleet=frozenset(v.system_id for v in cfg.vehicles),
        engine=EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05),
        propagation=PropagationConfig(staleness_timeout_s=2.0),
        mission_protocol=MissionProtocolConfig(timeout_s=1.5, item_timeout_s=0.8, max_retries=8),
        uploads=UploadPolicy(refusal_hold_s=120.0, retry_s=1.0), status_path=log_dir / "status.json")
    daemon = Daemon(settings)
    if args.patch_decisions_maxlen is not None:
        # A measurement aid, not a fix: Daemon.decisions is runner.py's (see the report).
        daemon.decisions = collections.deque(maxlen=args.patch_decisions_maxlen)
    if args.patch_slim_decisions:
        # The change proposed for runner.py, tried here without editing it: the history keeps
        # each decision without its matrices and problem (the log and last_decision have them).
        daemon.decisions = _SlimHistory(maxlen=daemon.decisions.maxlen)
    stop = asyncio.Event()
    runner = asyncio.create_task(daemon.run(stop))
    samples: list[dict[str, Any]] = []
    t0 = time.monotonic()
    end = t0 + args.minutes * 60.0
    next_sample = t0
    next_churn = t0 + args.churn_s
    victim = 10
    header = (f"{'t_s':>7} {'rss_MiB':>8} {'anon_MiB':>8} {'malloc_MiB':>10} {'mfree_MiB':>9} {'py_blocks':>9} "
              f"{'fds':>5} {'gc_objs':>9} {'msgs':>9} {'decis':>6} "
              f"{'up_ok':>6} {'up_fail':>7} {'retries':>7} {'log_MiB':>8}"
              + (f" {'traced_MiB':>9}" if probe is not None else ""))
    print(header, flush=True)
    while time.monotonic() < end and not runner.done():
        now = time.monotonic()
        if now >= next_sample:
            next_sample += args.every_s
            st = daemon.stats
            log = daemon.log_path
            m_used, m_free = malloc_kib()
            row = {"t_s": now - t0, "rss_kib": rss_kib(), "anon_kib": rss_anon_kib(),
                   "fds": open_fds(),
                   "malloc_used_kib": m_used, "malloc_free_kib": m_free,
                   "py_blocks": sys.getallocatedblocks(),
                   "gc_objects": gc_tracked_objects(), "messages": st.messages,
                   "decisions": st.decisions, "uploads_ok": st.uploads_succeeded,
                   "uploads_failed": st.uploads_failed, "retries": st.upload_retries,
                   "log_bytes": log.stat().st_size if log is not None and log.exists() else 0,
                   "traced_kib": probe.traced_kib() if probe is not None else -1}
            samples.append(row)
            print(f"{row['t_s']:7.0f} {row['rss_kib'] / 1024:8.1f} {row['anon_kib'] / 1024:8.1f} "
                  f"{row['malloc_used_kib'] / 1024:10.1f} {row['malloc_free_kib'] / 1024:9.1f} "
                  f"{row['py_blocks']:9d} {row['fds']:5d} "
                  f"{row['gc_objects']:9d} {row['messages']:9d} {row['decisions']:6d} "
                  f"{row['uploads_ok']:6d} {row['uploads_failed']:7d} {row['retries']:7d} "
                  f"{row['log_bytes'] / 2**20:8.1f}"
                  + (f" {row['traced_kib'] / 1024:9.1f}" if probe is not None else ""), flush=True)
            if probe is not None:
                probe.maybe_first(now - t0)
        if now >= next_churn:
            next_churn += args.churn_s
            victim = victim % len(cfg.vehicles) + 1
            if victim in (3, 5):
                victim += 1
            fleet.vehicle(victim).silence(duration_s=20.0)
            daemon.reload(make_tasks(home, args.tasks, rng))
        await asyncio.sleep(0.5)
    if probe is not None:
        probe.report(time.monotonic() - t0)
    print()
    print(writer_figures(daemon))
    if daemon.decisions:
        one = deep_size(daemon.decisions[-1])
        cap = daemon.decisions.maxlen
        held = list(daemon.decisions)
        every = deep_size(held) - sys.getsizeof(held)
        print(f"Daemon.decisions: {len(held)} held (maxlen {cap}): {every / 2**20:.2f} MiB deep "
              f"({every / len(held) / 1024:.1f} KiB each on average; the last alone "
              f"{one / 1024:.1f} KiB); {cap} full: ~{every / len(held) * (cap or 0) / 2**20:.1f} MiB")
    stop.set()
    await asyncio.wait_for(runner, 30.0)
    return samples


def report(samples: list[dict[str, Any]]) -> None:
    if len(samples) < 2:
        print("too few samples")
        return
    first, last = samples[0], samples[-1]
    half = [s for s in samples if s["t_s"] >= last["t_s"] / 2]
    t = np.array([s["t_s"] for s in half])
    rss = np.array([s["rss_kib"] / 1024 for s in half])
    slope = float(np.polyfit(t, rss, 1)[0]) * 3600 if len(half) >= 2 else float("nan")
    print()
    print("| figure | first sample | last sample | min | max |")
    print("|---|---|---|---|---|")
    for key, label, scale in (("rss_kib", "RSS (MiB)", 1 / 1024), ("fds", "open fds", 1),
                              ("gc_objects", "gc-tracked objects", 1)):
        vals = [s[key] * scale for s in samples]
        fmt = "{:.1f}" if scale != 1 else "{:d}"
        print(f"| {label} | {fmt.format(first[key] * scale)} | {fmt.format(last[key] * scale)} | "
              f"{fmt.format(min(vals))} | {fmt.format(max(vals))} |")
    print()
    print(f"duration {last['t_s']:.0f} s; RSS slope over the second half {slope:+.1f} MiB/h; "
          f"fds {first['fds']} -> {last['fds']}")
    print(f"messages {last['messages']}, decisions {last['decisions']}, uploads ok "
          f"{last['uploads_ok']}, failed {last['uploads_failed']}, retries {last['retries']}, "
          f"log {last['log_bytes'] / 2**20:.1f} MiB")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("--every-s", type=float, default=30.0, help="sample period")
    ap.add_argument("--churn-s", type=float, default=30.0,
                    help="silence one more vehicle for 20 s and move the tasks this often")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep-log", action="store_true", help="keep the MCAP log (printed path)")
    ap.add_argument("--tracemalloc", type=int, nargs="?", const=12, default=0, metavar="FRAMES",
                    help="trace allocations (FRAMES deep, 12 if not given; slows the run) and "
                         "print what grew between a snapshot after warm-up and the end, with "
                         "gc-tracked objects by type")
    ap.add_argument("--warmup-s", type=float, default=None,
                    help="--tracemalloc: first snapshot after this long (default: a third of "
                         "the run)")
    ap.add_argument("--patch-decisions-maxlen", type=int, default=None, metavar="N",
                    help="measurement aid: replace Daemon.decisions by a deque of N (runner.py "
                         "keeps 256), to see what else grows while it would still be filling")
    ap.add_argument("--without-chunk-index-fix", action="store_true",
                    help="for comparison: let mcap's Writer keep its own ChunkIndex objects "
                         "(as before gcs_alloc.mcaplog.writer.PackedChunkIndexes)")
    ap.add_argument("--patch-slim-decisions", action="store_true",
                    help="try the runner.py change proposed by the soak report: Daemon.decisions "
                         "keeps each decision without its matrices and problem")
    ap.add_argument("--top", type=int, default=25, help="--tracemalloc: rows to print")
    args = ap.parse_args(argv)
    if args.without_chunk_index_fix:
        import gcs_alloc.mcaplog.writer as writer_module

        writer_module._pack_chunk_indexes = lambda writer, cap: None  # type: ignore[assignment]
    probe = None
    if args.tracemalloc:
        warmup = args.warmup_s if args.warmup_s is not None else args.minutes * 20.0
        probe = MemoryProbe(frames=args.tracemalloc, warmup_s=warmup, top=args.top)
        probe.start()
    log_dir = Path(tempfile.mkdtemp(prefix="gcs-alloc-soak-"))
    cfg = make_fleet(args.vehicles, args.seed)
    print(f"soak: {args.vehicles} vehicles, {args.tasks} tasks, {args.minutes:g} min; "
          f"pid {os.getpid()}; log in {log_dir}", flush=True)
    try:
        with Fleet.start(cfg) as fleet:
            samples = asyncio.run(soak(args, fleet, cfg, log_dir, probe))
        report(samples)
    finally:
        if not args.keep_log:
            shutil.rmtree(log_dir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
