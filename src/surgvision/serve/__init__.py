"""The scrub nurse's map as a service (optional extra: ``pip install "surgvision[serve]"``).

A robot controller talks to it while it moves: one session per table, views added as the robot
takes them (pose + COCO predictions, or an image for the server's detector), hand-over and return
events as it passes instruments to the surgeon, and the current map and set checklist back
(MVVS paper, conclusion: the map "modified after every instrument movement"). Every accepted view
and event is committed to an SQLite log before the reply, and sessions are rebuilt from it on
start. Modules: :mod:`.schema` (request validation), :mod:`.session` (one table's live map),
:mod:`.ingest` (a view request to its location map), :mod:`.store` (the log), :mod:`.service`
(idempotent writes), :mod:`.app` (HTTP, the live page), :mod:`.server` (start it).
"""

from surgvision.serve.app import create_app
from surgvision.serve.server import ensure_token, read_token, serve
from surgvision.serve.service import MapService, NotFound
from surgvision.serve.session import STATUSES, Conflict, MapSession, SessionConfig
from surgvision.serve.store import Store

__all__ = ["STATUSES", "Conflict", "MapService", "MapSession", "NotFound", "SessionConfig", "Store", "create_app",
           "ensure_token", "read_token", "serve"]
