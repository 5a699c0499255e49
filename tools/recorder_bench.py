"""The recorder's own cost: a replay's recorded objects written by :class:`McapRecorder` alone.

Usage::

    python -m tools.recorder_bench [--seconds S] [--drive D] [--reps N] [--zstd L,...] [--json]

One ``replay --speed max`` of the shared DiRT stage (:mod:`tools.replay_bench`'s session,
``--seconds`` long) hands its ``(topic, t, object)`` items to a list instead of a recorder;
then, ``--reps`` times, a :class:`replays.recorder.McapRecorder` (with the robot: scenes,
and the derived ``/tf/*``) gets all of them at once and is closed: the writer works with
no loop beside it. Per run: process CPU and wall us per tick of that (min of the reps:
the box is shared), the writer and zstd threads' CPU, the file size. ``--zstd`` compares
chunk compression levels (the writer's default: :data:`replays.recorder.ZSTD_LEVEL`).
In a replay the writer shares the GIL with the loop, so its thread's CPU (less the
GIL-free zstd, which overlaps) is what recording adds to the replay's wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from cdpr.robot import load
from tools.replay_bench import ROBOT_OF, int_list, make_session


class _Capture:
    """Stands in for the replay's recorder: keeps the items, writes nothing."""

    queue_size = 1 << 62
    closed = False
    viewer: Any = None

    def __init__(self) -> None:
        self.items: list[tuple[str, float, object]] = []

    def record(self, topic: str, t: float, obj: object) -> None:
        self.items.append((topic, t, obj))

    def as_dict(self) -> dict[str, Any]:
        return {"queued": 0}

    def close(self, timeout: float = 0.0) -> None:
        self.closed = True


def capture(session: Path, drive: str) -> tuple[str, list[tuple[str, float, object]]]:
    """The decoder name and the items one replay of ``session`` records."""
    import replays.replay as replay

    got: dict[str, Any] = {}

    def open_capture(out: Any, metadata: Any, decoder: str, robot: Any) -> _Capture:
        got["decoder"], got["capture"] = decoder, _Capture()
        return got["capture"]  # type: ignore[no-any-return]

    opener = replay._open_recorder
    replay._open_recorder = open_capture  # type: ignore[assignment]
    try:
        with tempfile.TemporaryDirectory() as folder:
            replay.replay_session(session, out=Path(folder) / "unused.mcap", drive=drive,
                                  robot=ROBOT_OF[drive])
    finally:
        replay._open_recorder = opener  # type: ignore[assignment]
    return got["decoder"], got["capture"].items


def write_once(items: list[tuple[str, float, object]], decoder: str, robot_name: str,
               out: Path, zstd_level: int | None, block_items: int | None = None
               ) -> dict[str, float]:
    """All items through one recorder, timed from the first item to the closed file."""
    from replays import recorder as rec_module

    level = getattr(rec_module, "ZSTD_LEVEL", None)  # None: a recorder without the knob
    if zstd_level is not None:
        rec_module.ZSTD_LEVEL = zstd_level  # type: ignore[attr-defined]
    try:
        blocks = {} if block_items is None else {"block_items": block_items}
        rec = rec_module.McapRecorder(out, {"robot": robot_name}, queue_size=len(items) + 1,
                                      decoder=decoder, robot=load(robot_name), **blocks)
    finally:
        if level is not None:
            rec_module.ZSTD_LEVEL = level
    rec.warm_up()
    start, cpu = time.perf_counter(), time.process_time()
    rec._queue.extend(items)  # as record() would, without the caller's per-item check
    rec.close(timeout=600.0)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    stats = rec.as_dict()
    if stats["dropped"] or stats["errors"]:
        raise RuntimeError(f"recorder_bench: the recorder lost items: {stats}")
    return {"wall_s": wall, "cpu_s": cpu, "writer_cpu_s": stats.get("writer_cpu_s", math.nan),
            "compress_cpu_s": stats.get("compress_cpu_s", math.nan),
            "splice_s": stats.get("splice_s", math.nan),
            "mb": out.stat().st_size / 1e6, "messages": stats["written"]
            + stats["transforms"] + stats["scenes"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="session length, s")
    p.add_argument("--drive", default="servo", choices=sorted(ROBOT_OF))
    p.add_argument("--reps", type=int, default=4)
    p.add_argument("--zstd", type=int_list, default=[None], help="zstd levels to compare, e.g. 1,3")
    p.add_argument("--blocks", type=int_list, default=[None],
                   help="column block sizes to compare (block_items; 0: per message)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.reps < 1:
        print("recorder_bench: --reps: must be >= 1", file=sys.stderr)
        return 2
    levels: list[int | None] = args.zstd
    blocks: list[int | None] = args.blocks
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        session = make_session(tmp / "session.mcap", seconds=args.seconds)
        decoder, items = capture(session, args.drive)
        ticks = max(sum(1 for topic, _, _ in items if topic == "/loop/timing"), 1)
        for level in levels:
            for block in blocks:
                runs = [write_once(items, decoder, ROBOT_OF[args.drive], tmp / "out.mcap",
                                   level, block) for _ in range(args.reps)]
                best = min(runs, key=lambda r: r["cpu_s"])
                row = {"zstd": level, "block_items": block, "ticks": ticks,
                       "items": len(items), "messages": best["messages"], "mb": best["mb"],
                       **{k.replace("_s", "_us"): 1e6 * best[k] / ticks for k in (
                           "wall_s", "cpu_s", "writer_cpu_s", "compress_cpu_s",
                           "splice_s")}}
                row["gil_us"] = row["writer_cpu_us"] - row["splice_us"]
                rows.append(row)
                if not args.json:
                    print(f"zstd {'default' if level is None else level}, block "
                          f"{'default' if block is None else block}: {ticks} ticks, "
                          f"{row['messages']} messages: process CPU {row['cpu_us']:.1f} "
                          f"us/tick (writer thread {row['writer_cpu_us']:.1f}: GIL held "
                          f"{row['gil_us']:.1f}, splice kernel {row['splice_us']:.1f}; zstd "
                          f"{row['compress_cpu_us']:.1f}), wall {row['wall_us']:.1f} "
                          f"us/tick, {row['mb']:.2f} MB (min CPU of {args.reps})",
                          flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
