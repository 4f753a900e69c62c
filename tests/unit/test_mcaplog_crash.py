"""A writer process killed with SIGKILL leaves a log readable up to its last flush.

A real child process (no sockets) writes through :class:`McapLogWriter`, reports how much it has
flushed, and is killed mid-run while more messages sit unflushed in its memory.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gcs_alloc.mcaplog.errors import LogReadError
from gcs_alloc.mcaplog.reader import EndState, read_finished, read_stream

REPO = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(
    """
    import sys
    from gcs_alloc.mcaplog import topics as T
    from gcs_alloc.mcaplog.writer import McapLogWriter

    w = McapLogWriter.create_in_dir(sys.argv[1], "crash", software_version="crash-test",
                                    flush_every_messages=10, flush_interval_s=3600.0)
    w.start(now_s=0.0)
    w.register_all(T.STATIC_TOPICS)
    for i in range(25):  # 2 flushes (20 messages), then 5 messages only in memory
        w.write(T.DAEMON_EVENTS, {"kind": "tick", "message": str(i)}, log_time_ns=i,
                publish_time_ns=i, now_s=0.0)
    print(w.path, w.messages_written - w.messages_pending, flush=True)
    sys.stdin.read()  # wait to be killed
    """
)


@pytest.mark.integration
def test_sigkill_mid_write_keeps_everything_flushed(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        assert line, child.stderr.read() if child.stderr else ""
        path_text, durable_text = line.split()
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=30) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=30)
        for stream in (child.stdin, child.stdout, child.stderr):
            if stream is not None:
                stream.close()
    path = Path(path_text)
    assert path.parent == tmp_path and int(durable_text) == 20
    messages, summary = read_stream(path)
    assert [m.data["message"] for m in messages] == [str(i) for i in range(20)]
    assert summary.end is EndState.TRUNCATED
    assert summary.software_version == "crash-test"
    with pytest.raises(LogReadError, match="cut short"):
        list(read_finished(path))
