"""Start and stop node processes (our stand-in for `ros2 launch`, which PyPI lacks)."""

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Collection, Sequence


class NodeProcess:
    """One node in its own process; stopped with SIGINT, then SIGTERM, then SIGKILL."""

    def __init__(self, name: str, argv: Sequence[str], log_path: str | None = None,
                 env: dict | None = None, echo: Callable[[str], bool] | None = None,
                 cpus: Collection[int] | None = None):
        """Start `argv`; output goes to `log_path`, and lines `echo` accepts also to stdout.

        With `cpus`, the process (and every thread it starts later) runs only on those CPUs.
        """
        self.name = name
        self.argv = list(argv)
        self.log_path = log_path
        self._log = open(log_path, 'ab') if log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen(
            self.argv, stdout=subprocess.PIPE if echo else self._log,
            stderr=subprocess.STDOUT, env={**os.environ, **(env or {})},
            start_new_session=True,
        )
        if cpus:
            # Set before the child has started any thread (Python is still loading), so
            # its DDS and torch threads inherit it. exec (the ROS bootstrapper) keeps it.
            os.sched_setaffinity(self.proc.pid, set(cpus))
        self._echo_thread = None
        if echo:
            self._echo_thread = threading.Thread(target=self._pump, args=(echo,), daemon=True)
            self._echo_thread.start()

    def _pump(self, echo: Callable[[str], bool]) -> None:
        for raw in self.proc.stdout:
            if self._log is not subprocess.DEVNULL:
                self._log.write(raw)
                self._log.flush()
            line = raw.decode(errors='replace').rstrip()
            if echo(line):
                print(line, file=sys.stdout, flush=True)

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int:
        """Ask the node to shut down, escalating until it has; returns the exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if not self.alive():
                break
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            deadline = time.monotonic() + timeout
            while self.alive() and time.monotonic() < deadline:
                time.sleep(0.05)
        code = self.proc.wait()
        if self._echo_thread is not None:
            self._echo_thread.join(timeout=2.0)
        if self._log is not subprocess.DEVNULL:
            self._log.close()
        return code


def stop_all(procs: Sequence[NodeProcess]) -> dict[str, int]:
    """Stop every process (last started first); returns their exit codes by name."""
    return {p.name: p.stop() for p in reversed(list(procs))}
