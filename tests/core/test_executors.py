"""Stage-3 frames as Dask tasks give exactly the serial result; scheduler addresses are checked."""

import dataclasses
import sys

import numpy as np
import pytest

from sportreg.core import executors
from sportreg.core.postures.bp import BPParams
from sportreg.core.errors import ParameterError
from sportreg.core.refinement.registration import RegistrationParams, register
from test_registration_workers import _assert_same_candidates, _case


@pytest.mark.parametrize("bad", ["", "tcp://host:8786 extra", 8786])
def test_a_bad_scheduler_address_is_refused_naming_the_setting(bad):
    with pytest.raises(ParameterError, match="`dask_scheduler`"):
        executors.check_scheduler(bad)


def test_a_job_with_a_bad_scheduler_is_refused_when_built():
    from sportreg.core.job import RegistrationJob
    with pytest.raises(ParameterError, match="`dask_scheduler`"):
        RegistrationJob("ref.bvh", "out", dask_scheduler="tcp://host:8786 extra")
    assert RegistrationJob("ref.bvh", "out", dask_scheduler=" local").dask_scheduler == "local"


def test_without_dask_the_process_pool_serves_and_asking_for_dask_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` now fails, as when not installed
    with executors.frame_executor(1) as pool:
        assert pool.submit(abs, -3).result() == 3
    with pytest.raises(ParameterError, match="needs Dask: pip install"):
        with executors.dask_client("local"):
            pass


def test_an_unreachable_scheduler_names_its_address():
    pytest.importorskip("distributed")
    with pytest.raises(ParameterError, match="tcp://127.0.0.1:9"):
        with executors.dask_client("tcp://127.0.0.1:9", timeout_s=2):
            pass


def test_stage3_frames_on_a_dask_local_cluster_match_the_serial_run():
    pytest.importorskip("distributed")
    sk, body, ref, case, stage2 = _case()
    params = RegistrationParams(bp=BPParams(n_particles=8, n_iterations=2), n_candidates=4)
    serial = register(sk, body, ref, case.silhouettes, case.camera, stage2, params)
    seen = []
    on_dask = register(sk, body, ref, case.silhouettes, case.camera, stage2,
                       dataclasses.replace(params, n_workers=2), lambda s, i, n: seen.append(i), scheduler="local")
    assert sorted(seen) == [1, 2, 3, 4]
    _assert_same_candidates(serial.candidates, on_dask.candidates)
    np.testing.assert_array_equal(serial.chosen, on_dask.chosen)
    np.testing.assert_array_equal(serial.per_bone_error_deg, on_dask.per_bone_error_deg)
