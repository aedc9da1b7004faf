"""Shared helpers: atomic file writes and checksums, input checks, configs, progress display."""

from atgjax.utils.checks import check_array, check_positive
from atgjax.utils.config import ConfigError, UnknownKeyError, apply_overrides, load_config, parse_overrides
from atgjax.utils.io import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    atomic_savez,
    sha256_bytes,
    sha256_file,
)
from atgjax.utils.progress import progress

__all__ = [
    "ConfigError",
    "UnknownKeyError",
    "apply_overrides",
    "atomic_savez",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "check_array",
    "check_positive",
    "load_config",
    "parse_overrides",
    "progress",
    "sha256_bytes",
    "sha256_file",
]
