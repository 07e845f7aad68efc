"""Scrub-nurse table mapping (MVVS, Badilla-Solórzano et al., IJCARS 2023).

Data flow: a :class:`~surgvision.table.capture.Capture` (views, poses, clouds, predictions) →
per-view location maps (:mod:`~surgvision.table.locmap`) → multi-view voting
(:mod:`~surgvision.table.voting`) → convergence (:mod:`~surgvision.table.convergence`) →
evaluation against ground truth (:mod:`~surgvision.table.evaluate`).
"""
