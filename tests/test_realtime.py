"""bridge.realtime and live --rt-priority / --lock-memory: real scheduler and mlockall calls
(CI runs as root; elsewhere the refusals are checked instead)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from bridge.realtime import RealtimeError, lock_memory, set_fifo_priority

ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False


@pytest.mark.parametrize("bad", [0, 100, -1, 1.5, True, "10"])
def test_priority_outside_1_99_is_refused(bad: object) -> None:
    with pytest.raises(ValueError, match="--rt-priority must be an integer within 1-99"):
        set_fifo_priority(bad)  # type: ignore[arg-type]


def _in_child(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": os.getcwd()})


def test_fifo_priority_and_locked_memory_take_effect_or_say_why() -> None:
    # in a child process: the test runner itself must not become a SCHED_FIFO task
    child = _in_child(
        "import os\n"
        "from bridge.realtime import lock_memory, set_fifo_priority, RealtimeError\n"
        "try:\n"
        "    set_fifo_priority(7)\n"
        "    lock_memory()\n"
        "except RealtimeError as exc:\n"
        "    print('refused', exc)\n"
        "else:\n"
        "    print(os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority,"
        " [l for l in open('/proc/self/status') if l.startswith('VmLck')][0].split()[1])\n")
    assert child.returncode == 0, child.stderr
    words = child.stdout.split()
    if ROOT:
        assert words[0] == "True" and words[1] == "7"
        assert int(words[2]) > 1000  # kB locked: the interpreter, numpy, ...
    else:
        assert words[0] == "refused" and ("root" in child.stdout)


def test_live_reports_its_realtime_settings() -> None:
    if not ROOT:
        pytest.skip("needs root (CI runs as root)")
    proc = subprocess.run(
        [sys.executable, "-m", "bridge", "live", "--listen", "udp://127.0.0.1:0",
         "--duration", "0.3", "--rt-priority", "5", "--lock-memory", "--json", "--quiet"],
        capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["realtime"] == {"fifo_priority": 5, "memory_locked": True}
    assert summary["ticks"] >= 200


def test_refusal_is_an_oserror_with_the_reason() -> None:
    assert issubclass(RealtimeError, OSError)
    if not ROOT:
        with pytest.raises(RealtimeError, match="root"):
            lock_memory()
