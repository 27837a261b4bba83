"""Monocular vision library: camera models, features, PTAM-style tracking and mapping.

Modules (pure cores, no I/O except :mod:`vision.run`):

* :mod:`vision.camera` -- pinhole and FOV (ATAN) camera models from a validated calibration
  JSON; :data:`vision.camera.R_BODY_CAM`, the downward camera's mounting rotation.
* :mod:`vision.tracker` -- :class:`~vision.tracker.Tracker` (``process(frame, time_usec) ->
  TrackResult``, ``start_initialisation`` / ``finish_initialisation``, ``reset``).
* :mod:`vision.mapper` -- the mapping thread (keyframes, triangulation, local bundle
  adjustment, the keyframe cap); :mod:`vision.map` -- keyframes, points, snapshots.
* :mod:`vision.initialiser`, :mod:`vision.pose`, :mod:`vision.bundle`,
  :mod:`vision.relocaliser`, :mod:`vision.features`, :mod:`vision.geometry` -- the pieces.
* :mod:`vision.evaluation` -- Umeyama alignment, ATE, TUM files; :mod:`vision.run` -- the
  offline runner (``python -m vision.run``).
"""
