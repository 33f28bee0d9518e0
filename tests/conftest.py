"""Shared test set-up: Warp on the CPU device, quiet, one kernel cache for the whole run."""

import os
import sys

# Several pytest-xdist workers share the cores: one torch (OpenMP) thread each, also in the notebook
# kernels and torchrun ranks they start (inherited), or the workers' spinning threads fight over the cores.
if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)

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
    model, the trained runs) are built once per run; the notebook file alone takes ~8 of the ~17 CPU
    minutes (its notebooks feed each other, so it stays in one worker), so more than a few workers would
    only wait for it.
    """
    return max(1, min(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1), 4))


#: Test files handed out first, in this order (pyproject's addopts keep pytest-xdist from reordering): the two
#: longest (notebooks ~8 and Newton ~3.5 CPU minutes on 2 cores, see the CI log's slowest durations) go to
#: different workers, each worker's second file is short, then the other minute-long files; the short
#: files fill the end.
FIRST_FILES = ("test_notebooks.py", "test_newton_ref.py", "test_curriculum.py", "test_distributed.py", "test_train.py", "test_vehicle.py", "test_swae.py")


def pytest_collection_modifyitems(config, items):
    """Put the files of :data:`FIRST_FILES` first; the order inside a file is kept."""
    rank = {name: i for i, name in enumerate(FIRST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST_FILES)))
