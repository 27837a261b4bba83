"""``python -m sim``: run the simulator process."""

from sim.daemon import main

raise SystemExit(main())
