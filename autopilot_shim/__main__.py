"""``python -m autopilot_shim``: run the flight controller process."""

from autopilot_shim.daemon import main

raise SystemExit(main())
