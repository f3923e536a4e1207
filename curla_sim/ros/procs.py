"""Start and stop node processes (our stand-in for `ros2 launch`, which PyPI lacks).

Every node started here gets its launcher's pid in `PARENT_PID_ENV`; `run_node` asks the
kernel to send it SIGTERM when that process dies (PR_SET_PDEATHSIG), so a launcher killed
with SIGKILL leaves no node behind.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Collection, Sequence

PARENT_PID_ENV = 'CURLA_PARENT_PID'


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
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {}), PARENT_PID_ENV: str(os.getpid())},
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

    def signal(self, sig: int) -> None:
        """Send `sig` to the node's process group (nothing when it has exited)."""
        if self.alive():
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout: float = 5.0) -> int:
        """Ask the node to shut down, escalating until it has; returns the exit code."""
        return stop_all([self], timeout)[self.name]

    def close(self) -> int:
        """Wait for the exited process; finish its log. Returns the exit code."""
        code = self.proc.wait()
        if self._echo_thread is not None:
            self._echo_thread.join(timeout=2.0)
        if self._log is not subprocess.DEVNULL and not self._log.closed:
            self._log.close()
        return code

    def last_lines(self, n: int = 10) -> list[str]:
        """The last `n` lines of the node's log (for a report on why it died)."""
        if not self.log_path or not os.path.exists(self.log_path):
            return []
        with open(self.log_path, 'rb') as f:
            f.seek(max(0, os.path.getsize(self.log_path) - 16384))
            lines = f.read().decode(errors='replace').splitlines()
        return lines[-n:]


def stop_all(procs: Sequence[NodeProcess], timeout: float = 4.0) -> dict[str, int]:
    """Stop every process at once: SIGINT, then SIGTERM, then SIGKILL, `timeout` s apart.

    All nodes get each signal together (in reverse start order), so the whole graph is down
    within about 2 * timeout s, however many nodes there are; the recorder, started first,
    drains its queue and finalizes the bag on the first one.
    """
    procs = list(reversed(list(procs)))
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        for p in procs:
            p.signal(sig)
        deadline = time.monotonic() + timeout
        while any(p.alive() for p in procs) and time.monotonic() < deadline:
            time.sleep(0.05)
        if not any(p.alive() for p in procs):
            break
    return {p.name: p.close() for p in procs}
