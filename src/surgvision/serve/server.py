"""Start the map service: its data folder, token, detector and uvicorn on a loopback socket.

Secure by default: it binds 127.0.0.1, and the bearer token comes from a file (never from the
command line, where ``ps`` shows it): the file given, or ``DATA/token``, created with a random
token (mode 0600) on the first start.
"""

from __future__ import annotations

import gc
import os
import secrets
import socket
import subprocess
import sys
from pathlib import Path

import uvicorn

from surgvision.client import read_token
from surgvision.detection import load_detector
from surgvision.errors import InputError
from surgvision.io.atomic import write_text
from surgvision.serve.app import MAX_BODY, create_app
from surgvision.serve.service import MapService, warm_up


def ensure_token(data) -> Path:
    """``DATA/token``, written with a random token (0600) when it does not exist yet.

    Parameters
    ----------
    data : str or Path
        The data folder.

    Returns
    -------
    Path
        The token file.
    """
    path = Path(data) / "token"
    if not path.exists():
        # 0600 whatever the umask: outputs get the umask's mode (0644 under 022), a secret must not
        write_text(path, secrets.token_urlsafe(32) + "\n", mode=0o600)
    return path


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (``port`` 0: a free port the system picks).

    Parameters
    ----------
    host : str
        IPv4 or IPv6 address.
    port : int

    Returns
    -------
    socket.socket

    Raises
    ------
    InputError
        The address cannot be bound (in use, not local).
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP named: asyncio sets TCP_NODELAY on accepted connections only then (else a response
    # written in two parts waits for the client's delayed ACK, 40 ms)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise InputError(f"cannot listen on {host}:{port}: {e.strerror}", field="port") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def serve(data, host: str = "127.0.0.1", port: int = 8765, token_file=None, model=None,
          max_body: int = MAX_BODY, sync: str = "full") -> None:
    """Rebuild the sessions from ``DATA``'s log and serve them until interrupted.

    Prints one line on stdout once it listens: ``surgvision serve: http://HOST:PORT/ (...)``.

    Parameters
    ----------
    data : str or Path
        Data folder: ``surgvision.sqlite`` (the log) and, without ``token_file``, ``token``.
    host : str
        Address to bind (default loopback only).
    port : int
        TCP port; 0 picks a free one (printed).
    token_file : str or Path, optional
        File holding the bearer token of write requests; default ``DATA/token``.
    model : str or Path, optional
        Per-view detector model (``table train``) for views sent as images.
    max_body : int
        Largest accepted request body, bytes.
    sync : {"full", "normal"}
        Durability of each commit (:class:`~surgvision.serve.store.Store`).

    Raises
    ------
    InputError
        A bad token file, log, model or address.
    """
    data = Path(data)
    token_path = Path(token_file) if token_file else ensure_token(data)
    token = read_token(token_path)
    detector = load_detector(model) if model else None
    service = MapService.open(data, detector, sync)
    app = create_app(service, token, max_body)
    warm_up()
    # A full collection walks every object the collector tracks: the ~230,000 that the imports and
    # the replay leave took it 85-113 ms, a pause that every request in flight waits out (the p99 of
    # 'bench serve'). Frozen, they are never walked again; what sessions add later still is.
    gc.collect()
    gc.freeze()
    sock = bind(host, port)
    shown = f"[{host}]" if ":" in host else host
    n = sum(s.n_views for s in service.sessions.values())
    print(f"surgvision serve: http://{shown}:{sock.getsockname()[1]}/ (data {data}, {len(service.sessions)} sessions "
          f"with {n} views rebuilt, sync {sync}, token file {token_path})", flush=True)
    config = uvicorn.Config(app.state.asgi, log_level="warning", access_log=False, timeout_graceful_shutdown=2,
                            lifespan="off")
    try:
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        service.store.close()
        sys.stdout.flush()


def spawn(data, token_file, *options, stderr=None):
    """Start ``surgvision serve`` in a subprocess on a free loopback port and wait until it listens.

    For benchmarks and tests, which must talk to the service as a robot does: over HTTP, to
    another process.

    Parameters
    ----------
    data : str or Path
        Its data folder.
    token_file : str or Path
        Its token file.
    *options : str
        More command-line options (``--sync normal``, ``--model M``).
    stderr : file or int, optional
        Where its stderr goes (default: this process's).

    Returns
    -------
    proc : subprocess.Popen
        The service; its stdout is a pipe (close it after the process ends).
    url : str
        ``http://127.0.0.1:PORT``.

    Raises
    ------
    RuntimeError
        It exited before it listened (its stderr says why).
    """
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "surgvision.cli", "serve", "--data", str(data), "--port", "0",
                             "--token-file", str(token_file), *options], stdout=subprocess.PIPE, env=env, text=True,
                            stderr=stderr)
    line = proc.stdout.readline()
    if "http://" not in line:
        proc.kill()
        proc.wait()
        proc.stdout.close()
        raise RuntimeError(f"surgvision serve did not start: {line!r}")
    return proc, line.split()[2].rstrip("/")


def stop(proc, timeout: float = 20.0) -> None:
    """Stop a service of :func:`spawn` (SIGTERM: uvicorn finishes its requests), killing it after ``timeout``.

    Parameters
    ----------
    proc : subprocess.Popen
    timeout : float
        Seconds to wait.
    """
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    proc.stdout.close()

