"""bridge.realtime and live --rt-priority / --lock-memory: real scheduler and mlockall calls
(CI runs as root; elsewhere the refusals are checked instead)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys

import pytest

from bridge.realtime import RealtimeError, lock_memory, raise_zmq_io_threads, set_fifo_priority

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
    assert summary["realtime"] == {"fifo_priority": 5, "memory_locked": True,
                                   "zmq_io_priority": 6}
    assert summary["ticks"] >= 200


def test_refusal_is_an_oserror_with_the_reason() -> None:
    assert issubclass(RealtimeError, OSError)
    if not ROOT:
        with pytest.raises(RealtimeError, match="root"):
            lock_memory()


def test_zmq_io_threads_run_one_priority_above_a_fifo_loop() -> None:
    """Under SCHED_FIFO 7 the context's I/O thread, started by the first socket, runs
    under SCHED_FIFO 8 (read back from /proc); at 99 there is nothing above, and under
    normal scheduling nothing changes (None)."""
    assert raise_zmq_io_threads() is None  # this test process: normal scheduling
    if not ROOT:
        pytest.skip("needs SCHED_FIFO (CI runs as root)")
    child = _in_child(
        "import os, zmq\n"
        "from bridge.realtime import raise_zmq_io_threads, set_fifo_priority\n"
        "set_fifo_priority(7)\n"
        "io = raise_zmq_io_threads()\n"
        "sock = zmq.Context.instance().socket(zmq.PUB)\n"
        "sock.bind('tcp://127.0.0.1:*')\n"
        "import time\n"
        "deadline = time.monotonic() + 5.0\n"
        # the I/O thread names itself and takes its priority when it first runs, which a
        # FIFO 7 main thread on its CPU may delay: sleep (yield) until it has, at most 5 s
        "while True:\n"
        "    seen = []\n"
        "    for tid in os.listdir('/proc/self/task'):\n"
        "        name = open(f'/proc/self/task/{tid}/comm').read().strip()\n"
        "        fields = open(f'/proc/self/task/{tid}/stat').read().rsplit(')', 1)[1].split()\n"
        "        seen.append((name, int(fields[37]), int(fields[38])))\n"  # rt_priority, policy
        "    if any(s[0].startswith('ZMQbg/IO') for s in seen) or time.monotonic() > deadline:\n"
        "        break\n"
        "    time.sleep(0.01)\n"
        "print(io, os.sched_getparam(0).sched_priority, seen)\n"
        "sock.close(0)\n"
        "set_fifo_priority(99)\n"
        "print(raise_zmq_io_threads())\n")
    assert child.returncode == 0, child.stderr
    first, second = child.stdout.strip().splitlines()
    io, own, seen = first.split(" ", 2)
    assert (io, own) == ("8", "7")  # the loop's own priority is put back
    threads = ast.literal_eval(seen)
    io_threads = [t for t in threads if t[0].startswith("ZMQbg/IO")]
    assert io_threads and all(t[1:] == (8, 1) for t in io_threads), threads  # SCHED_FIFO 8
    assert second == "None"
