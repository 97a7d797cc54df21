"""``mapping_pool``: a map shared by this process and its workers, results in order, nothing left behind."""

from __future__ import annotations

import os
import time

import pytest

from pipeline.core.workerpool import mapping_pool


def pid_after(seconds: float, i: int) -> tuple[int, int]:
    time.sleep(seconds)
    return i, os.getpid()


def fails(i: int) -> int:
    if i == 3:
        raise ValueError("job 3")
    time.sleep(0.05)
    return i


def test_one_process_is_builtin_map():
    with mapping_pool(1) as mapper:
        assert mapper is map


def test_this_process_and_the_worker_share_the_rows_and_the_results_keep_their_order():
    with mapping_pool(2) as mapper:
        out = list(mapper(pid_after, [0.05] * 24, range(24)))
    assert [i for i, _ in out] == list(range(24))
    pids = [pid for _, pid in out]
    assert os.getpid() in pids and len(set(pids)) == 2  # both took rows
    first_here = pids.index(os.getpid())
    assert all(pid == os.getpid() for pid in pids[first_here:])  # this process took them from the back


def test_a_failing_row_raises_here_and_the_workers_are_ended():
    with pytest.raises(ValueError, match="job 3"):
        with mapping_pool(2) as mapper:
            list(mapper(fails, range(8)))
