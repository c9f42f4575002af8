"""Shared test set-up: Rerun analytics off, headless matplotlib."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_sessionstart(session):
    # rerun-sdk 0.41 reads no environment switch for this; its own CLI writes the opt-out
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if Path(rerun).exists():
        subprocess.run([rerun, "analytics", "disable"], capture_output=True, timeout=60)
