"""The package version (kept in core so that checkpoints can record it without importing above core)."""

__version__ = "0.1.0"
