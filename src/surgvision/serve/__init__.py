"""The scrub nurse's map as a service (optional extra: ``pip install "surgvision[serve]"``).

A robot controller talks to it while it moves: one session per table, views added as the robot
takes them (pose + COCO predictions, or an image for the server's detector), hand-over and return
events as it passes instruments to the surgeon, and the current map and set checklist back
(MVVS paper, conclusion: the map "modified after every instrument movement"). Every accepted view
and event is committed to an SQLite log before the reply, and sessions are rebuilt from it on
start. Modules: :mod:`.schema` (request validation), :mod:`.session` (one table's live map),
:mod:`.ingest` (a view request to its location map), :mod:`.store` (the log), :mod:`.service`
(idempotent writes), :mod:`.app` (HTTP, the live page), :mod:`.server` (start it).
Import what you need from the modules: ``surgvision.serve.server.serve`` starts it,
``surgvision.serve.service.MapService`` is the service without HTTP.
"""

__all__ = ["app", "ingest", "schema", "server", "service", "session", "store"]
