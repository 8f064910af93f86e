"""Dask worker preload: makes this checkout importable as ``sportreg`` in a Dask worker.

Tasks of a job list or of stage 3 are sportreg functions, so every worker imports this first::

    PYTHONPATH=/path/to/sportreg/scripts dask worker tcp://HOST:8786 --nthreads 1 --preload sportreg_dask_worker

(the same venv and repository path as the client; see docs/cli.md). ``core.executors`` preloads it in the
workers of its own LocalCluster.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import load_sportreg  # noqa: E402

load_sportreg()


def dask_setup(worker):
    """Dask's preload hook: the import above did the work."""
