"""Where independent tasks run: stage 3's video frames and a job list's jobs.

``scheduler`` picks the place, everywhere it is taken:

* ``None``: this machine. Stage-3 frames go to a fork process pool (workers inherit the loaded modules and
  never touch bpy); a job list's jobs run ``n_workers`` at a time, each in its own process (``core.jobs``).
* ``"local"``: a Dask ``LocalCluster`` of ``n_workers`` worker processes with one thread each, started here and
  closed afterwards.
* an address (``"tcp://host:8786"``): a running Dask scheduler; its workers must have been started with this
  checkout importable (``dask worker ADDRESS --nthreads 1 --preload sportreg_dask_worker`` with
  ``PYTHONPATH=REPO/scripts``, see docs/cli.md).

Dask (the ``distributed`` package) is imported only here and only when a scheduler is asked for, so ``core``
imports without it. Dask tasks get ``retries`` (an exception is retried; a task whose worker died is rescheduled by
the scheduler itself). Results do not depend on the place: every task is a pure function of its arguments, with
one caveat: numpy's BLAS rounds differently with its thread count (``OPENBLAS_NUM_THREADS=1`` against the default 2
here changed stage-3 candidates by up to 2e-15), and Dask's nanny sets those variables to 1 in its workers
(``distributed.nanny.pre-spawn-environ``), with ``MALLOC_TRIM_THRESHOLD_=65536``, which made a 2-frame job's process
spend 6 s in the kernel instead of 0.3 s. So our LocalCluster's workers get this process's environment, a job's
process gets the client's values of those variables (``client_env``), and frames sent to workers whose BLAS settings
differ log a warning.
"""

import logging
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

from .errors import ParameterError

log = logging.getLogger(__name__)

DASK_RETRIES = 2  # reruns of a task that raised; a killed worker's task is rescheduled besides these
# The preload module that makes this checkout importable as ``sportreg`` in a Dask worker (scripts/).
WORKER_PRELOAD_MODULE = "sportreg_dask_worker"
SCRIPTS_DIR = Path(__file__).resolve().parent.parent / "scripts"
BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
NANNY_ENV_VARS = BLAS_THREAD_VARS + ("MALLOC_TRIM_THRESHOLD_",)  # what Dask's nanny sets in its workers


def client_env():
    """This process's values (None: unset) of the variables Dask's nanny sets, to give a job's process the same."""
    return {k: os.environ.get(k) for k in NANNY_ENV_VARS}


def check_scheduler(scheduler):
    """``scheduler`` as given (None, "local" or an address), or ParameterError naming `dask_scheduler`."""
    if scheduler is None or scheduler == "local":
        return scheduler
    if not isinstance(scheduler, str) or not scheduler.strip() or " " in scheduler.strip():
        raise ParameterError(f"`dask_scheduler` must be \"local\" or a scheduler address such as "
                             f"tcp://host:8786, got {scheduler!r}.")
    return scheduler.strip()


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ParameterError("`dask_scheduler` needs Dask: pip install 'dask[distributed]' (see "
                             "requirements-test.txt for the tested version).") from None
    return distributed


def worker_preload():
    """The preload text a worker of our own LocalCluster runs: this checkout's scripts/ on its path, then the module
    that loads ``sportreg`` (a text preload, since Dask copies a preload *file* away from the repository)."""
    return f"import sys; sys.path.insert(0, {str(SCRIPTS_DIR)!r}); import {WORKER_PRELOAD_MODULE}"


def local_cluster(n_workers):
    """A Dask LocalCluster of ``n_workers`` processes, one thread each, whose workers can import ``sportreg``."""
    distributed = _distributed()
    import dask
    with dask.config.set({"distributed.nanny.pre-spawn-environ": {}}):  # workers get this process's environment
        return distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, preload=[worker_preload()])


@contextmanager
def dask_client(scheduler, n_workers=2, timeout_s=30.0):
    """A ``distributed.Client`` on ``scheduler`` ("local": a LocalCluster of ``n_workers`` started for the block),
    checked to reach workers that can import ``sportreg`` (``timeout_s`` to connect, then to see a worker); closed
    (and the LocalCluster stopped) afterwards."""
    scheduler = check_scheduler(scheduler)
    distributed = _distributed()
    cluster = local_cluster(max(n_workers, 1)) if scheduler == "local" else None
    try:
        try:
            client = distributed.Client(cluster if cluster is not None else scheduler, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError) as exc:
            raise ParameterError(f"`dask_scheduler`: cannot reach the Dask scheduler at {scheduler} ({exc}).") from None
        try:
            _check_workers(client, scheduler, timeout_s)
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _check_workers(client, scheduler, timeout_s):
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except TimeoutError:
        raise ParameterError(f"`dask_scheduler`: the Dask scheduler at {scheduler} has no worker (waited "
                             f"{timeout_s:g} s).") from None
    # A lambda travels by value (cloudpickle): it runs on workers that cannot import sportreg yet.
    ready = client.run(lambda: "sportreg" in sys.modules)
    missing = sorted(w for w, ok in ready.items() if not ok)
    if missing:
        raise ParameterError(f"`dask_scheduler`: the Dask workers {', '.join(missing)} of {scheduler} cannot run "
                             f"sportreg tasks: start them with PYTHONPATH={SCRIPTS_DIR} dask worker {scheduler} "
                             f"--nthreads 1 --preload {WORKER_PRELOAD_MODULE} (docs/cli.md).")


@contextmanager
def frame_executor(n_workers, scheduler=None, initializer=None):
    """A ``concurrent.futures`` executor for stage-3 frames: the fork process pool of ``n_workers`` (with
    ``initializer``), or Dask tasks on ``scheduler``."""
    if check_scheduler(scheduler) is None:
        with ProcessPoolExecutor(n_workers, mp_context=multiprocessing.get_context("fork"),
                                 initializer=initializer) as pool:
            yield pool
        return
    with dask_client(scheduler, n_workers) as client, client.get_executor(pure=False, retries=DASK_RETRIES) as ex:
        here = {k: os.environ.get(k) for k in BLAS_THREAD_VARS}
        theirs = client.run(lambda: {k: os.environ.get(k) for k in BLAS_THREAD_VARS})
        if any(env != here for env in theirs.values()):
            log.warning("stage 3 on Dask (%s): its workers' BLAS thread settings (%s) differ from this process's "
                        "(%s): results may differ in the last digits from a local run (see docs/cli.md)",
                        scheduler, sorted({str(e) for e in theirs.values()}), here)
        yield ex


@contextmanager
def job_executor(n_workers, scheduler=None):
    """A ``concurrent.futures`` executor for whole jobs (``core.jobs``): ``n_workers`` threads here, each waiting on
    one job's process, or Dask tasks on ``scheduler``."""
    if check_scheduler(scheduler) is None:
        with ThreadPoolExecutor(max(n_workers, 1), thread_name_prefix="sportreg-job") as pool:
            yield pool
        return
    with dask_client(scheduler, n_workers) as client, client.get_executor(pure=False, retries=DASK_RETRIES) as ex:
        yield ex
