"""The small pipeline job the pipeline tests share: the first sample frames, a small BP."""

from sportreg_paths import REPO

SAMPLE = REPO / "sample_scenes" / "sample_swing.bvh"
CASE = REPO / "sample_scenes" / "performer"
N_FRAMES = 3


def small_job(out, **kw):
    from sportreg.core.postures.bp import BPParams
    from sportreg.core.refinement.registration import RegistrationParams
    from sportreg.core.job import RegistrationJob
    args = dict(masks_path=str(CASE / "truth.npz"), camera_path=str(CASE / "case.json"),
                video_path=str(CASE / "video.mp4"), max_video_frames=N_FRAMES,
                registration=RegistrationParams(bp=BPParams(n_particles=10, n_iterations=3), n_candidates=3))
    args.update(kw)
    return RegistrationJob(str(SAMPLE), str(out), **args)
