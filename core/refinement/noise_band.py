"""The noise band of the reported per-bone error: how far the reported error may be from the true one.

Per video frame t' and bone j, three sources of the method's own uncertainty are combined:

* the candidates (stage 3's posture hypotheses): d_B per bone between the chosen candidate and each other one,
  weighted by how plausible that other one is, ``exp(-(d_S(l) / d_S(chosen) - 1) / distance_temperature)``
  (d_S: the silhouette distance of each candidate; a candidate that fits the silhouette as well as the chosen
  one counts fully, one 10 % worse by e^-1 at the default); the weighted RMS over the candidates, the chosen
  one counting as a zero;
* the BP particles: ``CandidateSet.spread_deg`` of the BP node that carries bone j (``body_tree``: every joint
  moves with its nearest BP ancestor);
* the stage-4 choice: it picks the candidate, so the candidates' spread is measured from the chosen one.

``band = scale x sqrt(candidate_rms^2 + particle_spread^2)``. ``scale`` is calibrated so that on the sample's
truth (``scripts/run_sample.sh``, ``band_coverage``) about 68 % of the (frame, bone) pairs have
|reported - true| <= band, the coverage of one standard deviation (docs/outputs.md gives the measurement; the
true error is the truth's posture against the expert at the product's own C, so timing errors do not count).
On the sample the flips touch few bones: the particles' spread is most of the band (without it, a median
band of 0 deg and 14 % coverage).
Bones that are not scored (NaN error) get a NaN band.
"""

from dataclasses import dataclass

import numpy as np

from ..body.posture_error import posture_error_deg
from ..body.skeleton import PostureSequence
from ..errors import ParameterError
from ..postures.body_tree import CMU_BP_JOINTS


@dataclass(frozen=True)
class NoiseBandParams:
    # The band's multiple of the combined spread: 1.48 gave 68 % coverage on the sample, 1.5 gives 0.683 there and
    # 0.711 with another BP seed (docs/outputs.md).
    scale: float = 1.5
    distance_temperature: float = 0.1  # relative d_S excess that divides a candidate's weight by e
    use_particles: bool = True  # include the BP particles' spread

    def __post_init__(self):
        for name in ("scale", "distance_temperature"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ParameterError(f"`{name}` must be finite and positive, got {value}.")


def node_owner(skeleton, bp_joints=CMU_BP_JOINTS):
    """(J,) index of the BP node (in the order of ``bp_joints`` present in the skeleton) that carries each joint."""
    nodes = [skeleton.index(n) for n in bp_joints if n in skeleton.joint_names]
    node_of = {j: k for k, j in enumerate(nodes)}
    if 0 not in node_of:
        raise ParameterError(f"`bp_joints` must include the root '{skeleton.joint_names[0]}'.")
    owner = np.empty(skeleton.n_joints, dtype=int)
    for j in range(skeleton.n_joints):
        owner[j] = node_of[j] if j in node_of else owner[skeleton.parent_indices[j]]
    return owner


def candidate_spread_deg(skeleton, candidate_set, chosen, distance_temperature):
    """(J,) weighted RMS of d_B per bone between the chosen candidate and the others (NaN on unscored bones)."""
    postures = candidate_set.postures
    chosen = max(int(chosen), 0)
    n = len(postures)
    if n < 2:
        err = posture_error_deg(skeleton, postures[chosen], postures[chosen]).per_bone_deg[0]
        return np.where(np.isfinite(err), 0.0, np.nan)
    d_s = np.asarray(candidate_set.distances, dtype=float)
    base = max(float(d_s[chosen]), 1e-12)
    w = np.exp(-np.clip(d_s / base - 1.0, 0.0, None) / distance_temperature)
    w[chosen] = 1.0
    w = w / w.sum()
    stack = PostureSequence(np.concatenate([p.root_translation_m for p in postures]),
                            np.concatenate([p.local_rotations_wxyz for p in postures]))
    same = PostureSequence(np.repeat(postures[chosen].root_translation_m, n, axis=0),
                           np.repeat(postures[chosen].local_rotations_wxyz, n, axis=0))
    err = posture_error_deg(skeleton, same, stack).per_bone_deg  # (n, J), zero on the chosen row
    return np.sqrt(np.einsum("l,lj->j", w, err ** 2))


def per_bone_band_deg(skeleton, candidate_sets, chosen, params=NoiseBandParams(), bp_joints=CMU_BP_JOINTS):
    """(n_frames, J) noise band in degrees, one row per candidate set (video frame), ``chosen`` its candidate."""
    if len(candidate_sets) != len(chosen):
        raise ParameterError(f"`chosen` has {len(chosen)} entries for {len(candidate_sets)} candidate sets.")
    owner = node_owner(skeleton, bp_joints)
    out = np.full((len(candidate_sets), skeleton.n_joints), np.nan)
    for i, (cs, l) in enumerate(zip(candidate_sets, chosen)):
        cand = candidate_spread_deg(skeleton, cs, l, params.distance_temperature)
        part = np.zeros(skeleton.n_joints)
        if params.use_particles and cs.spread_deg is not None and len(cs.spread_deg):
            part = np.asarray(cs.spread_deg, dtype=float)[np.clip(owner, 0, len(cs.spread_deg) - 1)]
        out[i] = params.scale * np.sqrt(cand ** 2 + part ** 2)
    return out


def band_coverage(reported_deg, true_deg, band_deg):
    """The fraction of (frame, bone) pairs, where all three are finite, with |reported - true| <= band, and
    how many pairs were counted."""
    r, t, b = (np.asarray(a, dtype=float) for a in (reported_deg, true_deg, band_deg))
    ok = np.isfinite(r) & np.isfinite(t) & np.isfinite(b)
    if not ok.any():
        return float("nan"), 0
    return float((np.abs(r - t)[ok] <= b[ok]).mean()), int(ok.sum())


def within_noise(error_deg, band_deg):
    """(…) bool: the reported error is below its band (it may be the method's noise); False where either is NaN."""
    e, b = np.asarray(error_deg, dtype=float), np.asarray(band_deg, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(e) & np.isfinite(b) & (e < b)
