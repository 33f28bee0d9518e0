"""Shared test set-up: Warp on the CPU device, quiet, one kernel cache for the whole run."""

import os

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING
if os.environ.get("WARP_CACHE_PATH"):
    wp.config.kernel_cache_dir = os.environ["WARP_CACHE_PATH"]
wp.init()

DEVICE = "cpu"


@pytest.fixture
def device():
    """The Warp device every test runs on."""
    return DEVICE


@pytest.fixture
def rng():
    """A fixed-seed numpy generator."""
    return np.random.default_rng(12345)


def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (pyproject's addopts): one worker per core this process may use, at most 4.

    Tests are handed out a file at a time (``--dist loadfile``), so module-scoped fixtures (the Newton
    model, the trained runs) are built once; the notebook file alone takes ~8 of the ~17 CPU minutes, so
    more than a few workers would only wait for it.
    """
    return max(1, min(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1), 4))
