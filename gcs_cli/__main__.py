"""``python -m gcs_cli``: same as ``gcs``."""

from gcs_cli.cli import main

raise SystemExit(main())
