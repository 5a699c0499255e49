"""Benchmark of a replay's session load (issue 16): ``load_session`` of one session file.

Usage::

    python -m tools.load_bench [SESSION.mcap] [--repeat N] [--vehicle] [--json]

Without SESSION it makes the whole shared DiRT stage once (``tools.replay_bench.
make_session``, ~30 s) in the temp folder and reuses it. Prints per run the wall and the
process CPU time (all threads: the decompression pool's included) and the best of
``--repeat`` runs. ``--vehicle`` decodes ``/vehicle/state`` too (a ``--from vehicle``
replay; a raw replay does not). Run it with another tree's interpreter from that tree's
folder (``cd ../main && .venv/bin/python /path/to/tools/load_bench.py``) to compare in
one sitting: the box's load moves both alike.
"""

from __future__ import annotations

import argparse
import inspect
import json
import tempfile
import time
from pathlib import Path
from typing import Any


def stage_session() -> Path:
    """The whole DiRT stage as a session (made once, kept in the temp folder)."""
    path = Path(tempfile.gettempdir()) / "cablesim_load_bench_stage.mcap"
    if not path.exists():
        from tools.replay_bench import make_session

        part = path.with_suffix(".part.mcap")
        make_session(part)
        part.rename(path)
    return path


def bench(path: Path, repeat: int, vehicle: bool) -> dict[str, Any]:
    """``repeat`` loads of ``path``: per run (wall s, CPU s), the best, the counts."""
    from replays.replay import load_session

    kwargs = {"vehicle": vehicle} if "vehicle" in inspect.signature(load_session).parameters \
        else {}
    load_session(Path(__file__).parents[1] / "tests" / "data" / "session_native.mcap")
    runs = []
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        session = load_session(path, **kwargs)
        runs.append((time.perf_counter() - wall, time.process_time() - cpu))
    return {"session": str(path), "bytes": path.stat().st_size,
            "messages": sum(session.topics.values()), "raw": len(session.raw),
            "vehicle": len(session.vehicle), "runs": runs,
            "best_wall_s": min(w for w, _ in runs), "best_cpu_s": min(c for _, c in runs)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("session", nargs="?", type=Path)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--vehicle", action="store_true", help="decode /vehicle/state too")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    out = bench(args.session or stage_session(), max(1, args.repeat), args.vehicle)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['session']}: {out['bytes'] / 1e6:.1f} MB, {out['messages']} messages, "
          f"{out['raw']} raw, {out['vehicle']} vehicle decoded")
    for wall, cpu in out["runs"]:
        print(f"  wall {wall:.3f} s  cpu {cpu:.3f} s")
    print(f"best: wall {out['best_wall_s']:.3f} s, cpu {out['best_cpu_s']:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
