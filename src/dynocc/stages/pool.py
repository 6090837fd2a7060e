"""One process-pool runner for the stages that work segment by segment (simulate, preprocess)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from tqdm.auto import tqdm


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
        with ProcessPoolExecutor(max_workers=num_workers) as pool:
            futures: dict[Any, int] = {
                pool.submit(function, *task): count for task, count in zip(tasks, frames)
            }
            for future in as_completed(futures):
                results.append(future.result())
                bar.update(futures[future])
    return results


__all__ = ["run_segments"]
