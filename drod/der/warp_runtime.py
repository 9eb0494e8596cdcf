"""Warp initialisation, done once per process, quietly, on the CPU device.

Warp compiles each Python module's kernels on first launch (seconds) and caches the binaries in its
kernel cache directory (``WARP_CACHE_PATH`` is honoured natively by Warp); nothing else is written.
"""

from __future__ import annotations

import os
import sys

import warp as wp

DEVICE = "cpu"

# Warp's greeting and per-module "compiled/loaded" lines are INFO messages; warnings still show.
wp.config.log_level = wp.LOG_WARNING

_initialised = False


def init():
    """Initialise Warp once (idempotent) and return the ``warp`` module.

    On machines without a GPU Warp's native library prints a CUDA-driver warning straight to the
    process's stderr during ``wp.init()``; drod only ever uses the CPU device, so stderr's file
    descriptor is pointed at /dev/null for the duration of that one call (Python exceptions still
    propagate normally).
    """
    global _initialised
    if not _initialised:
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError):
            saved = None
        try:
            if saved is not None:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 2)
                os.close(devnull)
            wp.init()
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
        _initialised = True
    return wp
