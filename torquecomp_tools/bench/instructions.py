"""`torquecomp bench instructions`: the replay's cost in CPU instructions per frame (cachegrind).

Wall-clock time on a shared machine moves by ±20 % between runs minutes apart (and more while
another process shares the core), which hides a 3 % change; the number of instructions a
replay executes does not depend on the neighbours. Method:

- frames: `--frames` consecutive frames of the perf bench's long log from its 30th minute (a
  drive cycle's mix of EV driving, locked stretches and shifts), pickled once; `--log FILE
  --first N` takes them from another log;
- a child interpreter (this one) replays them (`replay_frames`, a fresh compensator, `NullSink`),
  or only decodes them (`--mode decode`), under ``valgrind --tool=cachegrind --cache-sim=no``
  with address-space randomisation off (``setarch -R``) and `PYTHONHASHSEED=0`; `--tree DIR`
  puts another checkout's packages first on the child's path (a git worktree of an older
  commit: the same frames, the old code);
- the same child with zero frames is run too, and its count (start-up, imports, building the
  compensator) subtracted; the difference divided by the frames is the cost per frame;
- `--runs` repetitions (default 3): mean, min and max. The start-up's own count varies from run
  to run by about ±1.5 % (1.99-2.05 G instructions in three runs; the cause is not known), and the
  subtraction leaves that divided by the frames: on 3,000 frames the runs spread by ±8 %, on the
  default 60,000 frames of the hour three runs agreed to the instruction. Compare on 60,000
  frames or more.

Needs valgrind (Debian: ``apt-get install valgrind``); about 40 s per run for 60,000 frames.
"""

from __future__ import annotations

import os
import pickle
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from itertools import islice
from pathlib import Path
from typing import Any

from firmware_py.logs import LogStats, read_frames

from .machine import machine_info, save_result
from .perf import long_log

#: The frames start here in the long log (30 minutes of 6 messages at 100 Hz).
FIRST_FRAME = 1_080_000

_CHILD = """
import pickle, sys
from firmware_py.config import default_config_path, load_config
from firmware_py.loop import NullSink, replay_frames
from firmware_py.wiring import build_compensator
frames = pickle.load(open(sys.argv[1], "rb"))[: int(sys.argv[2])]
comp = build_compensator(load_config(default_config_path()), NullSink())
if sys.argv[3] == "decode":
    decoders = comp.codec.decoders
    for t_s, key, data in frames:
        decoders[key](data, t_s)
else:
    replay_frames(comp.loop, frames)
"""


def _contract_shim(tree: Path, scratch: Path) -> Path:
    """A folder holding `torquecomp_contract` as a link to the tree's dbc/: the contract package
    lives in a folder of another name, so the tree on the path alone leaves the installed one (this
    checkout's DBC and configuration, which an older tree's firmware may not read)."""
    shim = scratch / "tree-packages"
    shim.mkdir(exist_ok=True)
    link = shim / "torquecomp_contract"
    if not link.is_symlink():
        link.symlink_to((tree / "dbc").resolve(), target_is_directory=True)
    return shim


def _instructions(frames_file: Path, n: int, mode: str, tree: Path | None) -> int:
    """Instructions (cachegrind's I refs) of one child run over the first `n` frames."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    if tree is not None:  # another checkout's packages ahead of this one's
        env["PYTHONPATH"] = os.pathsep.join(
            p
            for p in (str(tree), str(_contract_shim(tree, frames_file.parent)), env.get("PYTHONPATH", ""))
            if p
        )
    command = [
        "setarch",
        "-R",
        "valgrind",
        "--tool=cachegrind",
        "--cache-sim=no",
        "--cachegrind-out-file=/dev/null",
        sys.executable,
        "-c",
        _CHILD,
        str(frames_file),
        str(n),
        mode,
    ]
    # run from the frames' directory: `python -c` puts the working directory first on the path
    done = subprocess.run(
        command, capture_output=True, text=True, env=env, cwd=frames_file.parent, check=False
    )
    found = re.search(r"I\s+refs:\s+([\d,]+)", done.stderr)
    if done.returncode != 0 or found is None:
        raise RuntimeError(f"cachegrind run failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return int(found.group(1).replace(",", ""))


def run_instructions(
    n_frames: int,
    runs: int,
    mode: str,
    tree: Path | None = None,
    log: Path | None = None,
    first: int = FIRST_FRAME,
) -> dict[str, Any]:
    for tool in ("valgrind", "setarch"):
        if shutil.which(tool) is None:
            raise SystemExit(
                f"bench instructions: {tool} not found (Debian: apt-get install valgrind util-linux)"
            )
    stats = LogStats()
    path = log if log is not None else long_log()
    frames = list(islice(read_frames(path, stats), first, first + n_frames))
    if len(frames) < n_frames:
        raise SystemExit(f"bench instructions: {path} has only {first + len(frames)} frames")
    with tempfile.TemporaryDirectory() as tmp:
        frames_file = Path(tmp) / "frames.pkl"
        with frames_file.open("wb") as f:
            pickle.dump(frames, f)
        per_frame = []
        for _ in range(runs):
            base = _instructions(frames_file, 0, mode, tree)
            full = _instructions(frames_file, n_frames, mode, tree)
            per_frame.append((full - base) / n_frames)
    return {
        "bench": "instructions",
        "mode": mode,
        "tree": str(tree) if tree is not None else None,
        "frames": n_frames,
        "log": str(path),
        "first_frame": first,
        "runs": runs,
        "instructions_per_frame": statistics.mean(per_frame),
        "instructions_per_frame_runs": per_frame,
    }


def main(
    json_path: Path | None,
    n_frames: int,
    runs: int,
    mode: str,
    tree: Path | None,
    log: Path | None,
    first: int,
) -> int:
    result = run_instructions(n_frames, runs, mode, tree, log, first)
    result["machine"] = machine_info()
    spread = result["instructions_per_frame_runs"]
    print(
        f"{mode}: {result['instructions_per_frame']:,.0f} instructions per frame "
        f"(mean of {runs}: {min(spread):,.0f}-{max(spread):,.0f}; {n_frames:,} frames of {result['log']} "
        f"from frame {result['first_frame']:,}; cachegrind, ASLR off)"
    )
    save_result(json_path, result)
    return 0
