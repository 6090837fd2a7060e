"""The tests' warm interpreter: a command's status, output and process are its own, and a
command its caller gave up on is killed, not left to run into the next one."""

from __future__ import annotations

import os
import subprocess
import time

import pytest
from warm_python import WarmPython


@pytest.fixture
def warm(tmp_path):
    with WarmPython(tmp_path / "warm", dict(os.environ), modules=()) as python:
        yield python


def _script(folder, name: str, body: str) -> str:
    path = folder / name
    path.write_text(body)
    return str(path)


def test_a_command_exits_with_its_own_status_and_output(warm, tmp_path):
    script = _script(tmp_path, "status.py", "import sys\nprint('out', sys.argv[1:])\nsys.exit(3)\n")
    done = warm.run([script, "a", "b"], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 3 and done.stdout == "out ['a', 'b']\n"
    fails = _script(tmp_path, "fails.py", "raise ValueError('named')\n")
    done = warm.run([fails], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 1 and "ValueError: named" in done.stderr


def test_a_command_given_up_on_is_killed_and_the_next_one_runs(warm, tmp_path):
    marker = tmp_path / "finished"
    slow = _script(
        tmp_path, "slow.py", f"import time\ntime.sleep(20)\nopen({str(marker)!r}, 'w').close()\n"
    )
    with pytest.raises(subprocess.TimeoutExpired):
        warm.run([slow], cwd=tmp_path, timeout=2)
    quick = _script(tmp_path, "quick.py", "print('next')\n")
    started = time.perf_counter()
    done = warm.run([quick], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout == "next\n"
    assert time.perf_counter() - started < 15, "the next command waited for the killed one"
    time.sleep(0.5)
    assert not marker.exists(), "the timed-out command kept running"


def test_a_command_line_that_is_not_a_script_runs_the_real_interpreter(warm, tmp_path):
    done = warm.run(["-c", "import sys; print(sys.flags.no_site)"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "0"
