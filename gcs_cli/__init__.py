"""Ground station command line: `gcs`."""
