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
