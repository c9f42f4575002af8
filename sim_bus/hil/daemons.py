"""The robots' daemons: in this process, or one ``locirl run`` process each."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .configs import config_toml


class InProcessDaemons:
    """The robots' daemons as :class:`locirl_hw.runtime.RobotDaemon` objects in this process."""

    def __init__(self, configs: list, telemetry: Any = None) -> None:
        from locirl_hw.runtime import RobotDaemon

        self.daemons = [RobotDaemon(c, telemetry=telemetry) for c in configs]

    def start(self) -> None:
        for d in self.daemons:
            d.start()

    def alive(self) -> bool:
        return all(d.running for d in self.daemons)

    def stop(self) -> None:
        for d in self.daemons:
            try:
                d.stop()
            except Exception:  # noqa: BLE001 - stop the others anyway
                pass

    def summaries(self) -> list[dict]:
        return [d.summary() for d in self.daemons]


class ProcessDaemons:
    """One ``locirl run --config FILE`` process per robot; configs and logs in ``workdir``."""

    def __init__(self, configs: list, workdir: str | Path) -> None:
        import sys

        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.configs = configs
        self.paths = []
        for c in configs:
            p = self.workdir / f"{c.name}.toml"
            p.touch(mode=0o600)  # a SecOC key is in it: readable by this user only
            p.write_text(config_toml(c))
            self.paths.append(p)
        self.procs: list = []
        self._python = sys.executable

    def command(self, path: Path) -> list[str]:
        """``locirl run --config PATH`` as ``python -m locirl_hw`` of this interpreter (no PATH lookup,
        nothing taken from a source tree: the installed package runs)."""
        return [self._python, "-m", "locirl_hw", "run", "--config", str(path)]

    def start(self) -> None:
        import subprocess

        for c, p in zip(self.configs, self.paths):
            err = open(self.workdir / f"{c.name}.stderr", "wb")
            self.procs.append(
                subprocess.Popen(self.command(p), stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT)
            )
            err.close()

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs)

    def kill(self, i: int, sig: int) -> None:
        self.procs[i].send_signal(sig)

    def stop(self, timeout: float = 10.0) -> list[int | None]:
        import signal
        import subprocess

        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes = []
        deadline = time.monotonic() + timeout
        for p in self.procs:
            try:
                codes.append(p.wait(timeout=max(0.1, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                p.kill()
                codes.append(p.wait())
        return codes

    def stderr(self, i: int) -> str:
        return (self.workdir / f"{self.configs[i].name}.stderr").read_text(errors="replace")
