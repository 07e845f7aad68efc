"""The map service as the tests run it: ``surgvision serve`` in a subprocess on a free loopback port."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

TOKEN = "test-token-0123456789abcdef"


class Server:
    """``surgvision serve --data DATA --port 0`` started and waited for; :meth:`stop` or :meth:`kill` it."""

    def __init__(self, data, token_file, *extra):
        self.data = data
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        self.log = open(os.path.join(str(data) + ".stderr"), "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "surgvision.cli", "serve", "--data", str(data), "--port", "0",
                                      "--token-file", str(token_file), *extra],
                                     stdout=subprocess.PIPE, stderr=self.log, env=env, text=True)
        line = []
        reader = threading.Thread(target=lambda: line.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(120)
        if not line or "http://" not in line[0]:
            self.proc.kill()
            self.proc.wait()
            self.proc.stdout.close()
            raise RuntimeError(f"the service did not start: {line} (stderr in {self.log.name})")
        self.banner = line[0].strip()
        self.url = self.banner.split()[2].rstrip("/")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()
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
