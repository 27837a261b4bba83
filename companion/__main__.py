"""``python -m companion``."""

from companion.daemon import main

raise SystemExit(main())
