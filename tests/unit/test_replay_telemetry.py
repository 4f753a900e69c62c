"""``gcs-alloc replay --from-telemetry``: the pipeline re-run from ``/telemetry/raw``.

The synthetic log is made by mock vehicles' real MAVLink packets going through the real registry,
propagation and engine; replay must re-derive every input from those packets alone, and catch a
packet or a pipeline setting that changed.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.cli import replay as cli
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.mcaplog.writer import McapLogWriter
from gcs_alloc.replay import Status, replay_log
from gcs_alloc.replay.pipeline import DEFAULT_PIPELINE
from gcs_alloc.replay.testing import write_synthetic_telemetry_log


def run_cli(*argv: str) -> tuple[int, str, str]:
    parser = argparse.ArgumentParser(prog="gcs-alloc")
    cli.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["replay", *argv])
    out, err = io.StringIO(), io.StringIO()
    return args.run(args, out=out, err=err), out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def telemetry_log() -> bytes:
    buf = io.BytesIO()
    info = write_synthetic_telemetry_log(buf)
    reasons = [ed.reason for ed in info.decisions]
    assert info.solved >= 3 and any("left" in r for r in reasons)  # the silent vehicle leaves
    return buf.getvalue()


def test_every_input_is_rederived_from_the_raw_telemetry(telemetry_log: bytes,
                                                         tmp_path: Path) -> None:
    path = tmp_path / "tele.mcap"
    path.write_bytes(telemetry_log)
    code, out, err = run_cli(str(path), "--from-telemetry")
    assert code == 0, out + err
    assert "raw packets re-ingested; pipeline settings logged" in out
    report = replay_log(path, from_telemetry=True)
    assert report.raw_packets > 100 and report.pipeline_source == "logged"
    assert all(d.status is Status.IDENTICAL for d in report.decisions)
    # Same packets, same code: the very same bits, covariances included.
    assert max(d.max_deviation for d in report.decisions) == 0.0


def rewrite_raw(src: bytes, dest: Path, edit: Any) -> None:
    w = McapLogWriter(dest, software_version="synthetic")
    w.start(now_s=0.0)
    w.register_all(T.STATIC_TOPICS)
    for m in read_finished(io.BytesIO(src)):
        data = json.loads(json.dumps(m.data))
        if m.topic == T.RAW_TELEMETRY.name:
            data = edit(data)
        w.write(m.topic, data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns,
                now_s=0.0)
    w.finish(now_s=0.0)


def test_a_changed_packet_shows_up_as_an_input_difference(telemetry_log: bytes,
                                                          tmp_path: Path) -> None:
    # Vehicle 2's receiver "reports" a 3x larger h_acc in every GPS_RAW_INT: as if the codec
    # had regressed on the h_acc scaling. Plain replay cannot see it; --from-telemetry must.
    enc = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)

    def worse_gps(data: dict[str, Any]) -> dict[str, Any]:
        raw = base64.b64decode(data["data_b64"])
        [msg] = mavlink2.MAVLink(None).parse_buffer(raw)
        if msg.get_type() == "GPS_RAW_INT" and msg.get_srcSystem() == 2:
            msg.h_acc *= 3
            enc.seq = msg.get_seq()
            data["data_b64"] = base64.b64encode(bytes(msg.pack(enc))).decode("ascii")
        return data

    path = tmp_path / "tampered.mcap"
    rewrite_raw(telemetry_log, path, worse_gps)
    assert run_cli(str(path))[0] == 0  # the logged inputs still give the logged decisions
    code, out, _ = run_cli(str(path), "--from-telemetry")
    assert code == 1
    assert "input.vehicles['2'].covariance_m2" in out
    assert "input.vehicles['1']" not in out and "input.vehicles['3']" not in out


def test_a_changed_pipeline_setting_is_caught(telemetry_log: bytes) -> None:
    noisier = dataclasses.replace(
        DEFAULT_PIPELINE,
        propagation=dataclasses.replace(DEFAULT_PIPELINE.propagation,
                                        accel_psd_horizontal_m2_s3=2.0))
    report = replay_log(io.BytesIO(telemetry_log), from_telemetry=True, pipeline=noisier)
    assert report.pipeline_source == "given" and report.exit_code == 1
    fields = {d.field.split("[")[0] for r in report.decisions for d in r.differences}
    assert "input.vehicles" in fields
    shorter = dataclasses.replace(
        DEFAULT_PIPELINE,
        propagation=dataclasses.replace(DEFAULT_PIPELINE.propagation, staleness_timeout_s=0.01))
    report = replay_log(io.BytesIO(telemetry_log), from_telemetry=True, pipeline=shorter)
    fields = {d.field for r in report.decisions for d in r.differences}
    assert "input.fleet" in fields  # every fix is "stale" at the decision: nobody eligible


def test_flags_that_do_not_go_together_exit_2(telemetry_log: bytes, tmp_path: Path) -> None:
    path = tmp_path / "tele.mcap"
    path.write_bytes(telemetry_log)
    code, _, err = run_cli(str(path), "--config", "x.toml")
    assert code == 2 and "--from-telemetry" in err
    code, _, err = run_cli(str(path), "--from-telemetry", "--policy", "mean")
    assert code == 2
    code, _, err = run_cli(str(path), "--from-telemetry", "--config", str(tmp_path / "no.toml"))
    assert code == 2 and "gcs-alloc replay:" in err
