"""The executors of studies/parallel.py: Dask is an optional extra, and its absence is a one-line error."""

import subprocess
import sys

import pytest

from ridelog.errors import RidelogError
from ridelog.studies.parallel import InlineExecutor, executor, map_ordered


def test_inline_and_pool_give_results_in_submission_order():
    with executor(1) as inline:
        assert isinstance(inline, InlineExecutor)
        assert map_ordered(lambda k: k * k, [3, 1, 2], inline, progress=False) == [9, 1, 4]
    with executor(2) as pool:
        assert map_ordered(abs, [-3, 1, -2], pool, progress=False) == [3, 1, 2]


def test_missing_dask_is_a_one_line_error():
    code = (
        "import sys; sys.modules['dask'] = None; sys.modules['dask.distributed'] = None\n"
        "from ridelog.studies.parallel import executor\n"
        "try:\n"
        "    with executor(scheduler='tcp://127.0.0.1:1'): pass\n"
        "except Exception as exc:\n"
        "    print(type(exc).__name__, exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out.startswith("RidelogError --scheduler tcp://127.0.0.1:1: Dask is not installed")
    assert "ridelog[dask]" in out and "\n" not in out


def test_errors_in_a_run_reach_the_caller():
    def boom(k):
        raise RidelogError(f"run {k}")

    with executor(1) as inline, pytest.raises(RidelogError, match="run 0"):
        map_ordered(boom, [0], inline, progress=False)
