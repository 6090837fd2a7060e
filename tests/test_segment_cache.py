"""The per-process segment cache: least recently used eviction by count and by bytes."""

from __future__ import annotations

import numpy as np
import torch

from dynocc.store.datasets import SegmentCache, value_nbytes


def _loader(loads: list[int]):
    def load(segment: int) -> dict:
        loads.append(segment)
        return {
            "eogm": np.full((10,), segment, np.float64),
            "mask": torch.zeros(20, dtype=torch.bool),
        }

    return load


def test_value_nbytes_counts_arrays_and_tensors_in_nested_containers():
    value = {"a": np.zeros((3, 4), np.float32), "b": [torch.zeros(5, dtype=torch.int64), "x"]}
    assert value_nbytes(value) == 3 * 4 * 4 + 5 * 8
    assert value_nbytes("not an array") == 0


def test_a_byte_limit_evicts_the_least_recently_used_segments_and_reloads_them():
    loads: list[int] = []
    per_segment = 10 * 8 + 20  # float64 (10,) + bool (20,)
    cache = SegmentCache(_loader(loads), max_bytes=2 * per_segment + 1)
    for segment in (0, 1, 0, 2):  # 0 used again before 2 arrives: 1 is the oldest
        assert cache[segment]["eogm"][0] == segment
    assert len(cache) == 2 and cache.nbytes == 2 * per_segment
    assert loads == [0, 1, 2]
    cache[1]  # evicted, so read again (and 0, now the oldest, goes)
    assert loads == [0, 1, 2, 1] and len(cache) == 2
    cache[2]
    assert loads == [0, 1, 2, 1], "a kept segment is not read again"


def test_a_segment_larger_than_the_limit_is_still_kept_alone():
    loads: list[int] = []
    cache = SegmentCache(_loader(loads), max_bytes=1)
    cache[0], cache[1]
    assert len(cache) == 1 and cache[1]["eogm"][0] == 1 and loads == [0, 1]


def test_without_limits_every_segment_is_kept():
    loads: list[int] = []
    cache = SegmentCache(_loader(loads))
    for segment in range(5):
        cache[segment]
    assert len(cache) == 5 and cache.nbytes == 0  # sizes are measured only under a limit
    for segment in range(5):
        cache[segment]
    assert loads == list(range(5))
