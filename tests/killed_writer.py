"""Kill a writing process half-way: the atomic-write tests of set files and results records share this."""

import os
import signal
import subprocess
import sys
from pathlib import Path

REPO = str(Path(__file__).resolve().parents[1])


def kill_while_writing(script: str, *args: str) -> None:
    """Run ``script`` (Python source) with ``args`` in a child process, wait until it prints "writing" (it
    must then hang inside its write), and SIGKILL it."""
    child = subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": REPO})
    try:
        assert child.stdout.readline().strip() == "writing"
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(30)


def leftovers(folder, name: str) -> list[str]:
    """The files in ``folder`` other than ``name`` that are not the hidden temporaries of writes to it."""
    return [n for n in os.listdir(folder) if n != name and not (n.startswith(f".{name}.") and n.endswith(".part"))]
