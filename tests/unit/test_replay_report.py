"""``gcs-alloc report``: a self-contained HTML page of a decision log, PNGs embedded."""

from __future__ import annotations

import argparse
import base64
import io
import re
from pathlib import Path

import pytest

from gcs_alloc.cli import report as cli
from gcs_alloc.replay.testing import write_synthetic_log

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_cli(*argv: str) -> tuple[int, str, str]:
    parser = argparse.ArgumentParser(prog="gcs-alloc")
    cli.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["report", *argv])
    out, err = io.StringIO(), io.StringIO()
    return args.run(args, out=out, err=err), out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("report") / "run.mcap"
    write_synthetic_log(path, steps=5)
    return path


def images(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


def test_the_page_is_self_contained_with_maps_series_and_uploads(log_file: Path,
                                                                 tmp_path: Path) -> None:
    out = tmp_path / "page.html"
    code, stdout, err = run_cli(str(log_file), "--out", str(out), "--png-dir",
                                str(tmp_path / "png"))
    assert code == 0, err
    assert "5 decisions" in stdout
    page = out.read_text(encoding="utf-8")
    pngs = images(page)
    # One map per solved decision (4 of 5: one had every vehicle held by the dwell time, and
    # this log holds no positions to draw them at), the fleet timeline, the cost/P(optimal pair)
    # series and the uploads figure.
    assert len(pngs) == 4 + 3 and all(p.startswith(PNG_MAGIC) for p in pngs)
    assert not re.search(r'(src|href)="(?!data:)', page)  # nothing fetched from elsewhere
    for needle in ("Decision 1 at t = 100.0 s", "Expected cost and P(optimal pair)", "Uploads",
                   "operator table", "Daemon events", "is the one being flown"):
        assert needle in page, needle
    assert page.count("<tr id='upload-") == 4
    files = sorted(p.name for p in (tmp_path / "png").iterdir())
    assert {"fleet-timeline.png", "cost-p-optimal.png", "uploads.png"} <= set(files)
    assert sum(1 for f in files if f.startswith("decision-")) == 4


def test_max_maps_limits_the_maps(log_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "page.html"
    assert run_cli(str(log_file), "--out", str(out), "--max-maps", "2")[0] == 0
    assert len(images(out.read_text(encoding="utf-8"))) == 2 + 3
    assert run_cli(str(log_file), "--out", str(out), "--max-maps", "0")[0] == 2


def test_a_log_cut_short_is_shown_as_far_as_it_goes(log_file: Path, tmp_path: Path) -> None:
    whole = log_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])
    code, stdout, _ = run_cli(str(cut))  # default output: next to the log
    assert code == 0 and "cut short" in stdout
    page = cut.with_suffix(".html").read_text(encoding="utf-8")
    assert "cut short" in page and "Decision 1" in page


def test_an_unreadable_log_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not mcap" * 20)
    code, _, err = run_cli(str(bad), "--out", str(tmp_path / "x.html"))
    assert code == 2 and "not an MCAP log" in err and not (tmp_path / "x.html").exists()
