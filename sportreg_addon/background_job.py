"""Running the pipeline in a background process, so that Blender stays responsive.

The operator writes the job's settings (``job.json``) into the output folder and starts
Blender (``blender -b --python background_job.py -- ...``; with the bpy module, the same
Python interpreter) on this very file. The child loads the add-on's package from its folder,
builds the ``RegistrationJob`` with :func:`job_from_settings` and calls ``pipeline.run_job``:
the same pipeline as the batch CLI. Progress goes to ``progress.jsonl`` (one JSON line per
callback: stage, i, n), the result to ``report.json`` (the pipeline's), the log to ``job.log``.
The parent polls those files from a timer; cancelling terminates the child.
"""

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)

JOB_FILE = "job.json"
PROGRESS_FILE = "progress.jsonl"
LOG_FILE = "job.log"
SUMMARY_FILE = "report.json"
PACKAGE_ROOT = Path(__file__).resolve().parent.parent  # the extension's folder (holds __init__.py)


def job_from_settings(settings):
    """The pipeline's ``RegistrationJob`` for a flat settings dict (the keys of :func:`settings_keys`)."""
    from dataclasses import replace

    from ..core.camera.solve import CameraSolveParams
    from ..core.temporal.alignment import AlignmentParams
    from ..core.refinement.registration import RegistrationParams
    from ..core.job import PhaseSettings, RegistrationJob

    unknown = set(settings) - set(settings_keys())
    if unknown:
        from ..core.errors import ParameterError
        raise ParameterError(f"job settings: unknown keys {sorted(unknown)}.")
    s = {k: settings.get(k) for k in settings_keys()}
    last_stage = int(s["last_stage"] or 4)
    registration = RegistrationParams()
    if s["n_candidates"] is not None:
        registration = replace(registration, n_candidates=int(s["n_candidates"]))
    if s["smoothness_per_deg"] is not None:
        registration = replace(registration, smoothness_per_deg=float(s["smoothness_per_deg"]))
    if s["deviation_smoothing_frames"] is not None:
        registration = replace(registration, deviation_smoothing_frames=float(s["deviation_smoothing_frames"]))
    return RegistrationJob(
        reference_path=s["reference_path"], output_dir=s["output_dir"],
        masks_path=s["masks_path"] if last_stage >= 2 else None,
        camera_path=s["camera_path"], camera_id=s["camera_id"] or None, video_path=s["video_path"],
        clean_plate_path=s["clean_plate_path"] or None, truth_dir=s["truth_dir"],
        bvh_scale_m_per_unit=s["bvh_scale_m_per_unit"],
        alignment=AlignmentParams(k=float(s["k"]), initial_yaw_deg=float(s["initial_yaw_deg"] or 0.0)),
        registration=registration, last_stage=last_stage,
        max_video_frames=s["max_video_frames"], save_blend=bool(s["save_blend"]),
        comparison_video=True if s["comparison_video"] is None else bool(s["comparison_video"]),
        body_model=s["body_model"] or RegistrationJob.body_model,
        phases=PhaseSettings(motion=s["phase_motion"] or "auto", handedness=s["handedness"],
                             event_frames=dict(s["phase_frames"] or {})),
        working_person_height_px=(RegistrationJob.working_person_height_px if s["working_person_height_px"] is None
                                  else int(s["working_person_height_px"])),
        camera_solve=CameraSolveParams(enabled=s["camera_solve"] is not False),
        camera_fov_deg=None if s["camera_fov_deg"] is None else float(s["camera_fov_deg"]))


def settings_keys():
    return ("reference_path", "output_dir", "masks_path", "camera_path", "camera_id", "video_path", "clean_plate_path",
            "truth_dir", "bvh_scale_m_per_unit", "k", "initial_yaw_deg", "last_stage", "max_video_frames",
            "n_candidates", "smoothness_per_deg", "deviation_smoothing_frames", "save_blend", "body_model",
            "comparison_video", "phase_motion", "handedness", "phase_frames", "working_person_height_px",
            "camera_solve", "camera_fov_deg")


class BackgroundJob:
    """One pipeline run in a child process; :meth:`poll` reads its progress without blocking."""

    def __init__(self, settings, package_name):
        job_from_settings(settings)  # bad parameters fail here, in the UI, not in the child
        self.settings = dict(settings)
        self.out = Path(settings["output_dir"])
        self.package_name = package_name
        self.process = None
        self.cancelled = False
        self.started_s = None

    def command(self):
        args = ["--", "--package", self.package_name, "--root", str(PACKAGE_ROOT), "--job",
                str(self.out / JOB_FILE)]
        import bpy
        if bpy.app.binary_path:  # a real Blender: run its own binary in background mode
            return [bpy.app.binary_path, "-b", "--python", str(Path(__file__).resolve()), *args]
        return [sys.executable, str(Path(__file__).resolve()), *args]  # the bpy module: this interpreter

    def start(self):
        self.out.mkdir(parents=True, exist_ok=True)
        for name in (PROGRESS_FILE, SUMMARY_FILE):
            (self.out / name).unlink(missing_ok=True)
        (self.out / JOB_FILE).write_text(json.dumps(self.settings, indent=2))
        with open(self.out / LOG_FILE, "w") as log_fh:
            self.process = subprocess.Popen(self.command(), stdout=log_fh, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, cwd=str(self.out),
                                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.started_s = time.monotonic()
        log.info("started background job %s (pid %d)", self.out, self.process.pid)
        return self

    def progress(self):
        """(stage, i, n) of the last progress line, or None before the first."""
        path = self.out / PROGRESS_FILE
        if not path.is_file():
            return None
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
        for line in reversed(lines):
            try:
                p = json.loads(line)
            except ValueError:  # a line being written
                continue
            return p["stage"], int(p["i"]), int(p["n"])
        return None

    def poll(self):
        """'running', 'ok', 'failed' or 'cancelled'."""
        if self.process is None:
            raise RuntimeError("BackgroundJob.poll before start")
        code = self.process.poll()
        if code is None:
            return "running"
        if self.cancelled:
            return "cancelled"
        summary = self.summary()
        if code == 0 and summary is not None and summary.get("status") == "ok":
            return "ok"
        return "failed"

    def summary(self):
        path = self.out / SUMMARY_FILE
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except ValueError:
            return None

    def message(self):
        """The job's outcome in one line: the pipeline's message, or the end of the child's log."""
        summary = self.summary()
        if summary is not None and summary.get("message"):
            return summary["message"]
        tail = (self.out / LOG_FILE).read_text().strip().splitlines()[-3:] if (self.out / LOG_FILE).is_file() else []
        return " | ".join(tail) or f"the background job exited with status {self.process.returncode}"

    def cancel(self, timeout_s=5.0):
        if self.process is not None and self.process.poll() is None:
            self.cancelled = True
            self.process.terminate()
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def wait(self, timeout_s=None, poll_s=0.2, on_progress=None):
        """Block until the child ends (headless use); ``on_progress(stage, i, n)`` on every new line."""
        last = None
        while self.poll() == "running":
            if timeout_s is not None and time.monotonic() - self.started_s > timeout_s:
                self.cancel()
                break
            p = self.progress()
            if on_progress and p is not None and p != last:
                on_progress(*p)
                last = p
            time.sleep(poll_s)
        return self.poll()


def run_from_file(job_path):
    """The child's side: run the job in ``job_path``; returns the process exit status (0 ok, 2 failed)."""
    import bpy

    from ..core.errors import SportregError
    from .pipeline import run_job

    job_path = Path(job_path)
    settings = json.loads(job_path.read_text())
    progress_path = job_path.parent / PROGRESS_FILE
    bpy.ops.wm.read_homefile(use_empty=True)  # the user's startup scene must not end up in result.blend

    def progress(stage, i, n):
        with open(progress_path, "a") as fh:
            fh.write(json.dumps({"stage": stage, "i": i, "n": n, "time_s": time.time()}) + "\n")

    try:
        job = job_from_settings(settings)
    except SportregError as exc:
        (job_path.parent / SUMMARY_FILE).write_text(json.dumps({"status": "failed", "message": str(exc)}))
        return 2
    result = run_job(job, progress)
    log.info("%s: %s", result.status, result.message)
    return 0 if result.status == "ok" else 2


def _child_main(argv):
    import argparse
    import importlib
    import importlib.util

    argv = argv[argv.index("--") + 1:] if "--" in argv else argv
    p = argparse.ArgumentParser(description="sportreg background job (started by the add-on)")
    p.add_argument("--package", required=True, help="the add-on's package name in the parent Blender")
    p.add_argument("--root", required=True, help="the add-on's folder (holds __init__.py)")
    p.add_argument("--job", required=True, help="job.json written by the add-on")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[sportreg] %(message)s")
    if args.package not in sys.modules:
        # The extension may be enabled here too (a real Blender with the user's preferences): then its
        # module is already loaded; otherwise load the package from its folder under the same name.
        try:
            importlib.import_module(args.package)
        except ImportError:
            spec = importlib.util.spec_from_file_location(args.package, Path(args.root) / "__init__.py",
                                                          submodule_search_locations=[args.root])
            module = importlib.util.module_from_spec(spec)
            sys.modules[args.package] = module
            spec.loader.exec_module(module)
    child = importlib.import_module(f"{args.package}.sportreg_addon.background_job")
    return child.run_from_file(args.job)


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv))
