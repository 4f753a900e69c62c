"""benchmarks/mission_loss.py, run as a user would (a subprocess), on few seeds.

The script simulates in virtual time, so these runs take well under a second each; what they
check is that it prints the table it promises and that its figures obey what must hold whatever
the timing: no loss means no retries and the same times for both waits, and the spec's fixed
waits do not depend on a warm-up read.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "mission_loss.py"
COLUMNS = ("flavour", "loss both ways", "waits", "warm-up read", "succeeded",
           "timed out, vehicle holds it", "failed", "succeeded on a re-ACK",
           "median / p95 / max time (succeeded)", "mean retries",
           "max of 100 ÷ median (share > 5×)")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, check=False)


def table(stdout: str) -> list[dict[str, str]]:
    lines = [line for line in stdout.splitlines() if line.startswith("|")]
    header = [cell.strip() for cell in lines[0].strip("|").split("|")]
    assert tuple(header) == COLUMNS
    assert set(lines[1].replace("|", "")) == {"-"}
    return [dict(zip(header, (c.strip() for c in line.strip("|").split("|")), strict=True))
            for line in lines[2:]]


def key(row: dict[str, str]) -> tuple[str, str, str, str]:
    return row["flavour"], row["loss both ways"], row["waits"], row["warm-up read"]


def test_default_rows_are_every_flavour_loss_waits_and_warmup() -> None:
    done = run("--seeds", "20")
    assert done.returncode == 0, done.stderr
    header = done.stdout.splitlines()[0]
    assert "20 seeds per row" in header and "8 items" in header and "20 ms" in header
    assert "`python benchmarks/mission_loss.py --seeds 20`" in header
    rows = table(done.stdout)
    assert [key(r) for r in rows] == [
        (flavour, loss, waits, warmup)
        for flavour in ("px4", "ardupilot")
        for loss in ("10%", "20%")
        for warmup in ("yes", "no")
        for waits in ("adaptive", "spec")
    ]
    for r in rows:
        counts = int(r["succeeded"]) + int(r["timed out, vehicle holds it"]) + int(r["failed"])
        assert counts == 20
        assert float(r["mean retries"]) > 0  # 10-20% loss of ~20 datagrams: some resend
    # The spec's waits never look at the round-trip estimate: the warm-up read changes nothing.
    by_key = {key(r): r for r in rows}
    for (flavour, loss, waits, warmup), r in by_key.items():
        if waits == "spec" and warmup == "yes":
            assert {k: v for k, v in r.items() if k != "warm-up read"} == {
                k: v for k, v in by_key[(flavour, loss, "spec", "no")].items()
                if k != "warm-up read"}


def test_no_loss_every_upload_succeeds_at_once_whatever_the_waits() -> None:
    done = run("--seeds", "20", "--loss", "0")
    assert done.returncode == 0, done.stderr
    rows = table(done.stdout)
    assert len(rows) == 8
    for r in rows:
        assert r["loss both ways"] == "0%"
        assert (r["succeeded"], r["timed out, vehicle holds it"], r["failed"]) == ("20", "0", "0")
        assert r["succeeded on a re-ACK"] == "0"
        assert r["mean retries"] == "0.00"
        assert r["max of 100 ÷ median (share > 5×)"] == "1.0× (0%)"  # every upload takes the same time
        # COUNT -> request 0, then 8 items each answered: 9 round trips of 2 x 20 ms.
        assert r["median / p95 / max time (succeeded)"] == "0.36 / 0.36 / 0.36 s"
    times = {key(r): r["median / p95 / max time (succeeded)"] for r in rows}
    for (flavour, loss, waits, warmup), value in times.items():
        assert value == times[(flavour, loss, "spec" if waits == "adaptive" else "adaptive",
                               warmup)]


def test_bad_option_is_refused_by_name() -> None:
    done = run("--loss", "1.5")
    assert done.returncode == 2
    assert "--loss" in done.stderr and "1.5" in done.stderr


def test_duplicates_alone_lose_nothing_and_a_bad_probability_is_refused() -> None:
    # Every datagram delivered twice half the time, none lost: no upload fails (the vehicle and
    # the client take the copies for what they are; ArduPilot's ERROR to a late copy of the last
    # item leaves "timed out, vehicle holds it", read back by the daemon), and the option is
    # checked.
    done = run("--seeds", "20", "--loss", "0", "--duplicate", "0.5", "--waits", "adaptive",
               "--warmup", "no", "--jitter-ms", "50")
    assert done.returncode == 0, done.stderr
    rows = table(done.stdout)
    assert [(r["flavour"], r["failed"]) for r in rows] == [("px4", "0"), ("ardupilot", "0")]
    assert all(int(r["succeeded"]) + int(r["timed out, vehicle holds it"]) == 20 for r in rows)
    assert rows[0]["succeeded"] == "20"  # PX4 re-ACKs a repeated last item
    assert "duplicates 50%" in done.stdout
    bad = run("--duplicate", "1.5")
    assert bad.returncode == 2 and "--duplicate" in bad.stderr and "1.5" in bad.stderr
