"""The per-bone noise band (core/refinement/noise_band.py) on hand-made candidate sets with known spreads."""

import numpy as np
import pytest

from sportreg.core.errors import ParameterError
from sportreg.core.postures.body_tree import CMU_BP_JOINTS
from sportreg.core.postures.candidates import CandidateSet
from sportreg.core.refinement.noise_band import (NoiseBandParams, band_coverage, node_owner, per_bone_band_deg,
                                                 within_noise)
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton
from test_joint_angles import UP, turned


@pytest.fixture(scope="module")
def skel():
    return cmu_like_skeleton()


def _set(skel, others, distances, spread=None):
    rest = skel.rest_posture(1)
    n_nodes = len([j for j in CMU_BP_JOINTS if j in skel.joint_names])
    return CandidateSet(postures=[rest] + others, flipped=[()] * (1 + len(others)),
                        distances=np.asarray(distances, float), segment_nodes=(), flip_probability=np.zeros(0),
                        spread_deg=np.zeros(n_nodes) if spread is None else spread)


def test_owner_maps_every_joint_to_its_bp_node(skel):
    owner = node_owner(skel)
    nodes = [j for j in CMU_BP_JOINTS if j in skel.joint_names]
    assert owner[skel.index("LHipJoint")] == nodes.index("Hips")
    assert owner[skel.index("LeftFingerBase")] == nodes.index("LeftHand")
    assert owner[skel.index("LeftShoulder")] == nodes.index("Spine1")
    assert owner[skel.index("LeftForeArm")] == nodes.index("LeftForeArm")


def test_an_equally_plausible_other_candidate_sets_the_band(skel):
    bent = turned(skel, [("LeftForeArm", -UP, 20.0)])
    j = skel.index("LeftForeArm")
    band = per_bone_band_deg(skel, [_set(skel, [bent], [0.05, 0.05])], [0], NoiseBandParams(scale=1.0))
    # Two equally weighted candidates, the chosen one at 0: RMS = sqrt(20^2 / 2).
    assert band[0, j] == pytest.approx(20.0 / np.sqrt(2), abs=1e-6)
    assert band[0, skel.index("RightForeArm")] == pytest.approx(0.0, abs=1e-6)
    assert np.isnan(band[0, skel.index("LeftHandIndex1")])  # unscored finger: no band
    # A candidate that fits the silhouette twice as badly hardly counts; the scale multiplies.
    worse = per_bone_band_deg(skel, [_set(skel, [bent], [0.05, 0.10])], [0], NoiseBandParams(scale=1.0))
    w = np.exp(-10.0)  # d_S 100 % worse, temperature 0.1
    assert worse[0, j] == pytest.approx(20.0 * np.sqrt(w / (1 + w)), abs=1e-6) and worse[0, j] < 0.2
    doubled = per_bone_band_deg(skel, [_set(skel, [bent], [0.05, 0.05])], [0], NoiseBandParams(scale=2.0))
    assert doubled[0, j] == pytest.approx(2 * band[0, j])
    # Chosen = the bent one: the spread is measured from it, the same by symmetry.
    other = per_bone_band_deg(skel, [_set(skel, [bent], [0.05, 0.05])], [1], NoiseBandParams(scale=1.0))
    assert other[0, j] == pytest.approx(band[0, j], abs=1e-6)


def test_particle_spread_adds_in_quadrature_on_the_node_s_bones(skel):
    nodes = [j for j in CMU_BP_JOINTS if j in skel.joint_names]
    spread = np.zeros(len(nodes))
    spread[nodes.index("LeftForeArm")] = 3.0
    bent = turned(skel, [("LeftForeArm", -UP, 8.0)])
    params = NoiseBandParams(scale=1.0)
    band = per_bone_band_deg(skel, [_set(skel, [bent], [0.05, 0.05], spread)], [0], params)
    j = skel.index("LeftForeArm")
    assert band[0, j] == pytest.approx(np.hypot(8.0 / np.sqrt(2), 3.0), abs=1e-6)
    alone = per_bone_band_deg(skel, [_set(skel, [], [0.05], spread)], [0], params)
    assert alone[0, j] == pytest.approx(3.0) and alone[0, skel.index("RightArm")] == 0.0
    no_particles = NoiseBandParams(scale=1.0, use_particles=False)
    off = per_bone_band_deg(skel, [_set(skel, [], [0.05], spread)], [0], no_particles)
    assert off[0, j] == 0.0


def test_coverage_and_flags():
    reported = np.array([[1.0, 5.0], [np.nan, 2.0]])
    true = np.array([[2.0, 1.0], [3.0, 2.5]])
    band = np.array([[1.5, 1.0], [1.0, 1.0]])
    assert band_coverage(reported, true, band) == (pytest.approx(2 / 3), 3)
    assert within_noise(reported, band).tolist() == [[True, False], [False, False]]
    with pytest.raises(ParameterError, match="scale"):
        NoiseBandParams(scale=0.0)
    with pytest.raises(ParameterError, match="chosen"):
        per_bone_band_deg(cmu_like_skeleton(), [], [0])
