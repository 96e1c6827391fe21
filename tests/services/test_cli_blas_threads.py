"""The tmsbot command keeps numpy's BLAS to one thread a process (services/cli.py): OpenBLAS's
own threads busy-wait after each product and took cores the real-time chain needed."""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = (
    "import os, numpy as np; a = np.ones((400, 400)); a @ a; "
    "print(os.environ.get('OPENBLAS_NUM_THREADS'), len(os.listdir('/proc/self/task')))"
)


def probe(first: str, env: dict[str, str]) -> tuple[str, int]:
    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run(
        [sys.executable, "-c", first + PROBE], env=base | env, capture_output=True, text=True,
        check=True, timeout=60,
    ).stdout.split()  # fmt: skip
    return out[0], int(out[1])


def test_the_cli_sets_one_blas_thread_before_numpy_loads_and_a_users_value_wins():
    value, threads = probe("import tmsbot.services.cli; ", {})
    assert value == "1"
    _, threads_one = probe("", {"OPENBLAS_NUM_THREADS": "1"})
    assert threads == threads_one  # no BLAS worker threads beyond the single-threaded run
    value, _ = probe("import tmsbot.services.cli; ", {"OPENBLAS_NUM_THREADS": "2"})
    assert value == "2"
