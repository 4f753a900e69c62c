"""The report as a user sees it: rendered by headless Chromium, from a real demo log.

A fresh ``gcs-alloc demo`` run (the mock fleet and the daemon on free loopback ports) and the demo
run kept in tests/data (refusals made good, clears) are turned into pages with ``gcs-alloc
report`` and opened in Chromium (Debian's ``chromium``, driven over the DevTools protocol:
``chromium.py``). Checked as a user would see them: the console says nothing wrong, every
figure is there, loaded and not blank, and each upload's result reads as its log record says —
"verified" for those the log says verified, none of them "failed".

Without Chromium the test is skipped and says how to install it; ``.ci/run`` installs it (and
with ``CI`` set, a missing Chromium fails the test rather than skipping it).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from chromium import INSTALL_COMMAND, Chromium, find_chromium
from daemon_harness import free_udp_base

from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.report.html import write_report

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
# The schema-1 demo log, kept whole: its uploads include two refusals made good.
GOLDEN = REPO / "tests" / "data" / "legacy" / "golden-demo-v1.mcap"

#: What the page shows, read in the browser: every figure (loaded, size, share of non-white
#: pixels, drawn on a canvas), and every upload row's cells as the user reads them.
PROBE = """
(() => {
  const figures = [...document.querySelectorAll('img')].map(img => {
    let ink = 0;
    if (img.complete && img.naturalWidth > 0) {
      const c = document.createElement('canvas');
      c.width = 200; c.height = Math.max(1, Math.round(200 * img.naturalHeight / img.naturalWidth));
      const g = c.getContext('2d');
      g.drawImage(img, 0, 0, c.width, c.height);
      const px = g.getImageData(0, 0, c.width, c.height).data;
      let n = 0;
      for (let k = 0; k < px.length; k += 4) if (px[k] < 235 || px[k+1] < 235 || px[k+2] < 235) n++;
      ink = n / (c.width * c.height);
    }
    return {name: img.dataset.figure || '', complete: img.complete, width: img.naturalWidth,
            height: img.naturalHeight, shown: img.getBoundingClientRect().width, ink: ink};
  });
  const uploads = [...document.querySelectorAll('table.uploads tr.upload')].map(tr =>
    [...tr.cells].map(td => td.innerText.trim()));
  return {title: document.title, figures: figures, uploads: uploads,
          sections: document.querySelectorAll('section.decision').length,
          text: document.body.innerText};
})()
"""


@pytest.fixture(scope="module")
def browser():
    exe = find_chromium()
    if exe is None and os.environ.get("CI"):
        pytest.fail(f"no Chromium in CI: .ci/run should have run `{INSTALL_COMMAND}`")
    if exe is None:
        pytest.skip(f"no Chromium to render the report in: install it with `{INSTALL_COMMAND}` "
                    "(.ci/run does)")
    with Chromium(exe) as b:
        yield b


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh ``gcs-alloc demo`` run: the demo's configs with the ports moved to free ones."""
    tmp = tmp_path_factory.mktemp("demo")
    base = free_udp_base(4)
    config = (REPO / "config" / "daemon-demo.toml").read_text(encoding="utf-8")
    fleet = (REPO / "config" / "sitl-paper-scenario-2.toml").read_text(encoding="utf-8")
    for k in range(4):
        config = config.replace(f"127.0.0.1:{14540 + k}", f"127.0.0.1:{base + k}")
    config = config.replace('"../logs"', '"logs"').replace('"../logs/status.json"',
                                                           '"logs/status.json"')
    fleet = fleet.replace("base_port = 14540", f"base_port = {base}")
    assert str(base) in config and f"base_port = {base}" in fleet
    (tmp / "daemon.toml").write_text(config, encoding="utf-8")
    (tmp / "fleet.toml").write_text(fleet, encoding="utf-8")
    exe = Path(sys.executable).with_name("gcs-alloc")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gcs_alloc.cli.main"]
    run = subprocess.run([*cmd, "demo", "--config", str(tmp / "daemon.toml"), "--fleet",
                          str(tmp / "fleet.toml"), "--timeout-s", "40"],
                         capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stdout + run.stderr
    [log] = sorted((tmp / "logs").glob("*.mcap"))
    return log


def expected_results(log: Path) -> list[tuple[str, str | None, str]]:
    """(vehicle, task, what its result must read as), straight from the log's records."""
    out = []
    for m in read_stream(log, topics=["/mission/upload"])[0]:
        r: dict[str, Any] = m.data
        if r["verified"]:
            shown = "cleared" if r.get("task_id") is None else "verified"
        else:
            shown = "not verified" if r.get("transfer") == "UploadSucceeded" else "failed"
        out.append((str(r["sysid"]), r.get("task_id"), shown))
    return out


def look(browser: Chromium, log: Path, tmp_path: Path) -> tuple[dict[str, Any], list[str]]:
    page_path = tmp_path / f"{log.stem}.html"
    data = write_report(log, page_path)
    page = browser.open(page_path.as_uri())
    seen = page.evaluate(PROBE)
    assert seen["sections"] == len(data.decisions)
    return seen, page.console_problems()


def check_page(seen: dict[str, Any], problems: list[str], log: Path) -> None:
    assert problems == []
    names = [f["name"] for f in seen["figures"]]
    for needed in ("fleet-timeline", "cost-p-optimal", "uploads"):
        assert needed in names, names
    assert any(re.fullmatch(r"decision-\d+", n) for n in names), names
    for f in seen["figures"]:
        assert f["complete"] and f["width"] > 300 and f["height"] > 150, f
        assert f["shown"] > 300, f  # laid out at a readable size
        assert 0.01 < f["ink"] < 0.9, f  # drawn on, not blank (nor a black box)
    expected = expected_results(log)
    rows = seen["uploads"]
    assert len(rows) == len(expected)
    for (vehicle, task, shown), cells in zip(expected, rows, strict=True):
        # cells: #, vehicle, decision, task, attempt, retries, result, started, duration
        assert cells[1] == vehicle and cells[3] == (task or "(clear)"), cells
        result = cells[6]
        assert result.startswith(shown) or (shown == "not verified"
                                             and result.startswith("accepted, not verified")), \
            (shown, result)
        if shown in ("verified", "cleared"):
            assert "failed" not in result, result
        if task is not None:
            assert cells[2].isdigit(), cells  # linked to its decision
    assert "Decision 1 at t =" in seen["text"]


def test_a_fresh_demo_log_reads_as_logged_in_chromium(browser: Chromium, demo_log: Path,
                                                      tmp_path: Path) -> None:
    t0 = time.monotonic()
    seen, problems = look(browser, demo_log, tmp_path)
    check_page(seen, problems, demo_log)
    verified = sum(1 for _, task, shown in expected_results(demo_log)
                   if task is not None and shown == "verified")
    assert verified >= 4  # every vehicle of the demo got its mission
    assert time.monotonic() - t0 < 15.0


def test_the_kept_demo_log_shows_its_refusals_made_good_in_chromium(browser: Chromium,
                                                                    tmp_path: Path) -> None:
    seen, problems = look(browser, GOLDEN, tmp_path)
    check_page(seen, problems, GOLDEN)
    failed = [cells for cells in seen["uploads"] if cells[6].startswith("failed")]
    assert len(failed) == 2 and all("tried again: verified" in c[6] for c in failed)
