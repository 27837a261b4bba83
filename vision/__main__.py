"""``python -m vision``: the offline runner, ``python -m vision.run`` (an image folder or a
video to a TUM trajectory)."""

from vision.run import main

raise SystemExit(main())
