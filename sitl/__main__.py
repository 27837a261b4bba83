"""``python -m sitl``: the ``sitl`` command (the launcher), for an environment whose
scripts directory is not on PATH."""

from sitl.launcher import main

raise SystemExit(main())
