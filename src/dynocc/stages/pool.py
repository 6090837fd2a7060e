"""One process-pool runner for the stages that work segment by segment (simulate, preprocess).

Its workers die with the stage: a worker asks the kernel for SIGKILL when its parent dies
(Linux ``prctl(PR_SET_PDEATHSIG)``), and, where that is not available, a watchdog thread
ends it within ``PARENT_POLL_S`` of the parent's death. So a stage killed with ``kill -9`` or
SIGTERM leaves no worker that writes the remaining segments into its outputs (a write in
flight leaves only its temp file, which is never renamed into place).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from tqdm.auto import tqdm

PARENT_POLL_S = 0.2
_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    """Worker initializer: end this process as soon as ``parent_pid`` is gone."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="dynocc-parent-watchdog", daemon=True).start()


def run_segments(
    function: Callable[..., dict],
    tasks: Sequence[tuple],
    frames: Sequence[int],
    num_workers: int,
    desc: str,
) -> list[dict]:
    """``function(*task)`` for every task, with a progress bar in frames.

    Args:
        function: a picklable top-level function; one call processes one segment and returns
            its statistics.
        tasks: the argument tuples, one per segment.
        frames: frames of each task (the progress bar's unit).
        num_workers: processes; 1 (or a single task) runs in this process.
        desc: the progress bar's label.

    Returns:
        The results in completion order (the order of ``tasks`` when run in this process).
    """
    results: list[dict] = []
    with tqdm(total=sum(frames), desc=desc, unit="frame", dynamic_ncols=True) as bar:
        if num_workers == 1 or len(tasks) <= 1:
            for task, count in zip(tasks, frames):
                results.append(function(*task))
                bar.update(count)
            return results
        with ProcessPoolExecutor(
            max_workers=num_workers, initializer=_die_with_parent, initargs=(os.getpid(),)
        ) as pool:
            futures: dict[Any, int] = {
                pool.submit(function, *task): count for task, count in zip(tasks, frames)
            }
            for future in as_completed(futures):
                results.append(future.result())
                bar.update(futures[future])
    return results


__all__ = ["run_segments"]
