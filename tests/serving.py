"""The map service as the tests run it: ``surgvision serve`` in a subprocess on a free loopback port."""

from __future__ import annotations

import os
import signal
import time

from surgvision.serve.server import spawn, stop

TOKEN = "test-token-0123456789abcdef"


class Server:
    """``surgvision serve --data DATA --port 0`` started and waited for; :meth:`stop` or :meth:`kill` it."""

    def __init__(self, data, token_file, *extra):
        self.data = data
        self.log = open(os.path.join(str(data) + ".stderr"), "ab")
        self.proc, self.url = spawn(data, token_file, *extra, stderr=self.log)

    def stop(self):
        stop(self.proc)
        self.log.close()

    def kill(self):
        """kill -9: no shutdown, no checkpoint."""
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self.proc.stdout.close()
        self.log.close()


def write_token(path):
    path.write_text(TOKEN + "\n")
    return path


def wait_until(fn, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not fn():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not reached")
        time.sleep(0.02)
