"""glibc keeps freed image buffers for reuse after ``surveyor.memory.keep_freed_memory``."""

import subprocess
import sys

import pytest

# In a fresh interpreter: allocate and free a 64 MB pyramid-like set of buffers twice, count the
# minor page faults of the second round (the kernel zero-fills each page faulted in).
SCRIPT = """
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from surveyor.memory import keep_freed_memory
    assert keep_freed_memory()
def round_():
    bufs = [np.ones(2_000_000, np.float32) for _ in range(8)]  # 8 MB each
    del bufs
round_()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
round_()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _second_round_faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_freed_buffers_are_reused_instead_of_faulted_in_again():
    # ~15 600 pages a round; glibc 2.36 by default gives back and faults in ~4 400 of them again.
    assert _second_round_faults("default") > 1000
    assert _second_round_faults("keep") < 100


def test_the_command_line_keeps_freed_memory(monkeypatch):
    import surveyor.cli as cli

    calls = []
    monkeypatch.setattr(cli, "keep_freed_memory", lambda: calls.append(1) or True)
    assert cli.main(["--version"]) == 0
    assert calls == [1]
