"""Job lists: many batch jobs (reference, video, camera, settings), each in its own output folder.

A job list is a TOML file (a ``[defaults]`` table and ``[[job]]`` tables) or a CSV file (a header row, one job a
row). A job's keys are the batch CLI's options without the dashes (``max_video_frames`` for
``--max-video-frames``; ``JOB_KEYS``) plus ``name`` (default ``job01``, ``job02``, ...) and ``out`` (default: the
name). Input paths are relative to the job list's folder, ``out`` to the list's output folder.

Each job runs as its own process of ``scripts/sportreg_batch.py`` (bpy holds one global scene per process), so a
job follows the one-job rules: its cache in ``out/cache``, a rerun resumes it, ``report.json`` written atomically
whatever happens. Its console output goes to ``out/job.log``. Jobs run ``n_workers`` at a time on this machine or
as Dask tasks (``core.executors``); a failed job (exit 2) is a status in the summary, never an exception that
stops the others. ``jobs_summary.csv`` / ``jobs_summary.json`` in the list's output folder are rewritten after
every job with each job's status, message and headline figures from its ``report.json``.
"""

import csv
import dataclasses
import io
import json
import logging
import os
import re
import shlex
import socket
import subprocess
import sys
import time
import tomllib
import uuid
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path

from .io.atomic import atomic_write_json, atomic_write_text
from .errors import InputFileError, ParameterError
from .executors import SCRIPTS_DIR, check_scheduler, client_env, job_executor

log = logging.getLogger(__name__)

BATCH_SCRIPT = SCRIPTS_DIR / "sportreg_batch.py"
SUMMARY_CSV, SUMMARY_JSON, JOB_LOG = "jobs_summary.csv", "jobs_summary.json", "job.log"
# A job's keys and the kind of their values: the batch CLI's options (docs/cli.md). "path" values are resolved
# against the job list's folder; "flag" is true/false; "size" is [W, H].
JOB_KEYS = {
    "reference": "path", "video": "path", "masks": "path", "camera": "path", "clean_plate": "path",
    "truth": "path", "config": "path", "camera_id": "str", "reference_armature": "str", "body": "str",
    "dask_scheduler": "str", "bvh_scale": "float", "k": "float", "yaw_deg": "float", "camera_distance_m": "float",
    "stages": "int", "max_video_frames": "int", "workers": "int", "image_size": "size",
    "paper_timing": "flag", "no_cache": "flag", "no_blend": "flag", "no_export": "flag",
    "no_video": "flag"}
JOB_WORKERS = 1  # a job's stage-3 processes unless it says `workers`: a job list's parallelism is across jobs
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
# The job's process asks the kernel to kill it when the process that started it dies (Linux PR_SET_PDEATHSIG): a
# killed Dask worker must not leave its job running beside the retry, which writes to the same folder.
_LAUNCH = ("import ctypes, os, runpy, signal, sys\n"
           "if sys.platform.startswith('linux'):\n"
           "    ctypes.CDLL(None).prctl(1, signal.SIGKILL)\n"
           "    if os.getppid() != int(sys.argv[1]):\n"
           "        os._exit(137)\n"
           "sys.argv = sys.argv[2:]\n"
           "runpy.run_path(sys.argv[0], run_name='__main__')\n")


@dataclass(frozen=True)
class JobSpec:
    """One job of a list: ``options`` are (key, value) pairs of ``JOB_KEYS`` with absolute paths."""

    name: str
    output_dir: str
    options: tuple
    source: str = ""  # the job list it came from (for messages)

    def option(self, key, default=None):
        return dict(self.options).get(key, default)

    def argv(self):
        """The batch command-line options of this job (``--out`` included)."""
        args = []
        for key, value in self.options:
            flag, kind = "--" + key.replace("_", "-"), JOB_KEYS[key]
            if kind == "flag":
                args += [flag] if value else []
            elif kind == "size":
                args += [flag, str(value[0]), str(value[1])]
            else:
                args += [flag, str(value)]
        return args + ["--out", self.output_dir]


@dataclass
class JobOutcome:
    """What a job ended with: ``status`` "ok", "failed", "interrupted" or "pending" (not finished yet)."""

    name: str
    status: str
    message: str
    output_dir: str
    exit_code: int | None = None
    wall_s: float | None = None
    cpu_s: float | None = None  # the job's process and its stage-3 workers, user + system
    failed_stage: str | None = None
    figures: dict = field(default_factory=dict)  # headline figures from report.json (``headline``)

    def row(self):
        flat = dataclasses.asdict(self)
        flat.update(flat.pop("figures"))
        return flat


def parse_job_list(path, output_root):
    """The jobs of a TOML or CSV job list; InputFileError naming the file and the job for anything wrong in it."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputFileError(path, f"cannot read the job list ({exc.strerror or exc}).") from None
    suffix = path.suffix.lower()
    if suffix == ".toml":
        entries = _toml_entries(path, text)
    elif suffix == ".csv":
        entries = _csv_entries(path, text)
    else:
        raise InputFileError(path, "a job list is a .toml or a .csv file.")
    if not entries:
        raise InputFileError(path, "the job list holds no job.")
    jobs, folders = [], {}
    for i, (where, raw) in enumerate(entries, 1):
        job = _job(path, Path(output_root), i, where, raw)
        for other in jobs:
            if other.name == job.name:
                raise InputFileError(path, f"{where}: the name {job.name!r} is taken by another job.")
        if job.output_dir in folders:
            raise InputFileError(path, f"{where}: job {job.name!r} writes to {job.output_dir}, as job "
                                       f"{folders[job.output_dir]!r} does: each job needs its own folder.")
        folders[job.output_dir] = job.name
        jobs.append(job)
    return jobs


def _toml_entries(path, text):
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(path, f"not valid TOML ({exc}).") from None
    unknown = sorted(set(data) - {"defaults", "job"})
    if unknown:
        raise InputFileError(path, f"unknown table or key `{unknown[0]}` (a job list has [defaults] and [[job]]).")
    defaults, jobs = data.get("defaults", {}), data.get("job", [])
    if not isinstance(defaults, dict) or not isinstance(jobs, list) or not all(isinstance(j, dict) for j in jobs):
        raise InputFileError(path, "[defaults] must be a table and the jobs [[job]] tables.")
    for key in ("name", "out"):
        if key in defaults:
            raise InputFileError(path, f"[defaults]: `{key}` is set per job, not for all.")
    return [(f"[[job]] {i}", {**defaults, **job}) for i, job in enumerate(jobs, 1)]


def _csv_entries(path, text):
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in reader.fieldnames or []]
    for column in header:
        if column not in JOB_KEYS and column not in ("name", "out"):
            raise InputFileError(path, f"unknown column `{column}` (known: name, out, {', '.join(JOB_KEYS)}).")
    entries = []
    for row in reader:
        values = {k.strip(): v.strip() for k, v in row.items() if k is not None and v is not None and v.strip()}
        if None in row:
            raise InputFileError(path, f"line {reader.line_num}: more cells than the header has columns.")
        if values:
            entries.append((f"line {reader.line_num}", {k: _from_text(path, reader.line_num, k, v)
                                                        for k, v in values.items()}))
    return entries


def _from_text(path, line, key, text):
    """A CSV cell as the TOML value it stands for (by the key's kind)."""
    kind = JOB_KEYS.get(key, "str")
    try:
        if kind == "int":
            return int(text)
        if kind == "float":
            return float(text)
        if kind == "size":
            return [int(v) for v in re.split(r"[x ,]+", text)]
    except ValueError:
        raise InputFileError(path, f"line {line}: `{key}` must be {_KIND_TEXT[kind]}, got {text!r}.") from None
    if kind == "flag":
        lowered = text.lower()
        if lowered not in ("true", "false", "yes", "no", "1", "0"):
            raise InputFileError(path, f"line {line}: `{key}` must be {_KIND_TEXT[kind]}, got {text!r}.")
        return lowered in ("true", "yes", "1")
    return text


_KIND_TEXT = {"path": "a path (text)", "str": "text", "int": "a whole number", "float": "a number",
              "flag": "true or false", "size": "two whole numbers (W, H; 320x240 in a CSV cell)"}


def _checked(kind, value):
    if kind in ("path", "str"):
        return isinstance(value, str) and value != ""
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "float":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "flag":
        return isinstance(value, bool)
    return (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value))


def _job(path, output_root, index, where, raw):
    name = raw.get("name", f"job{index:02d}")
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise InputFileError(path, f"{where}: `name` must be letters, digits, '.', '_' or '-' (a folder name), "
                                   f"got {name!r}.")
    where = f"{where} ({name})"
    options = []
    for key, value in raw.items():
        if key in ("name", "out"):
            continue
        if key not in JOB_KEYS:
            raise InputFileError(path, f"{where}: unknown setting `{key}` (known: name, out, "
                                       f"{', '.join(JOB_KEYS)}).")
        kind = JOB_KEYS[key]
        if not _checked(kind, value):
            raise InputFileError(path, f"{where}: `{key}` must be {_KIND_TEXT[kind]}, got {value!r}.")
        if kind == "path":
            value = str((path.parent / value).resolve())
        options.append((key, value))
    keys = {k for k, _ in options}
    if "reference" not in keys:
        raise InputFileError(path, f"{where}: no `reference` (the expert's motion file).")
    if "workers" not in keys:
        options.append(("workers", JOB_WORKERS))
    out = raw.get("out", name)
    if not isinstance(out, str) or not out:
        raise InputFileError(path, f"{where}: `out` must be a folder (text), got {out!r}.")
    return JobSpec(name, str((output_root / out).resolve()), tuple(options), str(path))


def headline(report):
    """The summary's figures of one job from its ``report.json`` payload (None where the job has none)."""
    figures = report.get("figures", {})
    s2, s34 = figures.get("stage2", {}), figures.get("stages34", {})
    c_error = s34.get("mean_abs_correspondence_error_frames", s2.get("mean_abs_correspondence_error_frames"))
    return {"n_video_frames": s2.get("n_video_frames"), "stage2_mean_cost": s2.get("mean_cost"),
            "median_yaw_deg": s2.get("median_yaw_deg"), "performer_size_factor": s2.get("performer_size_factor"),
            "motion_contrast": s2.get("motion_contrast"), "mean_posture_error_deg": s34.get("mean_posture_error_deg"),
            "posture_vs_truth_deg": s34.get("posture_vs_truth_deg"), "correspondence_error_frames": c_error,
            "n_warnings": len(report.get("warnings", []))}


HEADLINE_KEYS = tuple(headline({}))


def run_job_process(spec, env_vars=None):
    """Run one job in its own process of the batch script (on this machine or a Dask worker) and return its
    JobOutcome; ``env_vars``: values (None: unset) for the process's environment (``executors.client_env``)."""
    out = Path(spec.output_dir)
    t0, start_ns = time.perf_counter(), time.time_ns()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return JobOutcome(spec.name, "failed", f"{out}: the output folder cannot be created ({exc.strerror or exc}).",
                          str(out), wall_s=0.0)
    env = dict(os.environ)
    for key, value in (env_vars or {}).items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    cmd = [sys.executable, "-c", _LAUNCH, str(os.getpid()), str(BATCH_SCRIPT), *spec.argv()]
    with open(out / JOB_LOG, "a") as fh:  # appended: a retried job's log keeps every attempt
        fh.write(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} on {socket.gethostname()}: "
                 f"{shlex.join([sys.executable, *cmd[4:]])}\n")
        fh.flush()
        code, cpu_s = _wait(subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                             cwd=SCRIPTS_DIR.parent))
    report = {}
    path = out / "report.json"
    if path.is_file() and path.stat().st_mtime_ns >= start_ns:  # this run's report, not one left by an earlier run
        report = json.loads(path.read_text())
    status = {0: "ok", 130: "interrupted"}.get(code, "failed")
    message = report.get("message") or _last_error(out / JOB_LOG) or f"the batch ended with exit status {code}."
    if code < 0:
        message = f"the job's process was ended by signal {-code}; {message}"
    return JobOutcome(spec.name, status, message, str(out), code, round(time.perf_counter() - t0, 2), cpu_s,
                      report.get("failed_stage"), headline(report))


def _wait(proc):
    """(exit code, CPU seconds) of ``proc``: wait4 gives this child's own CPU time (RUSAGE_CHILDREN would add the
    jobs other threads wait on); None where there is no wait4."""
    if not hasattr(os, "wait4"):
        return proc.wait(), None
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, round(usage.ru_utime + usage.ru_stime, 2)


def _last_error(log_path):
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    errors = [ln for ln in lines if "error:" in ln]
    return errors[-1].split("error:", 1)[1].strip() if errors else None


def _duration(seconds):
    return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"


class _Tally:
    """Counts finished jobs and tells ``progress`` one line per event, with an ETA: the mean time of a finished job
    times the jobs left, over the jobs that run at a time."""

    def __init__(self, n, n_parallel, progress):
        self.n, self.n_parallel, self.progress, self.t0 = n, n_parallel, progress, time.perf_counter()
        self.done = self.failed = 0
        self.walls_s = []

    def tell(self, text):
        if self.progress is not None:
            self.progress(text)
        else:
            log.info("%s", text)

    def line(self):
        left = self.n - self.done - self.failed
        text = f"jobs: {self.done} done, {self.failed} failed, {left} left"
        if left and self.walls_s:
            eta_s = sum(self.walls_s) / len(self.walls_s) * left / min(self.n_parallel, left)
            text += f", about {_duration(eta_s)} left"
        self.tell(text)

    def finished(self, outcome):
        if outcome.wall_s:
            self.walls_s.append(outcome.wall_s)
        if outcome.status == "ok":
            self.done += 1
            self.tell(f"job {outcome.name}: ok in {_duration(outcome.wall_s or 0.0)}: {outcome.message}")
        else:
            self.failed += 1
            self.tell(f"job {outcome.name}: {outcome.status} (exit {outcome.exit_code}): {outcome.message} "
                      f"(log: {Path(outcome.output_dir) / JOB_LOG})")
        self.line()


def run_job_list(jobs, summary_dir, n_workers=2, scheduler=None, progress=None):
    """Run ``jobs`` (JobSpecs) ``n_workers`` at a time here, or as Dask tasks on ``scheduler`` ("local" or an
    address); returns their JobOutcomes in list order and keeps ``jobs_summary.*`` in ``summary_dir`` up to date.
    ``progress(text)`` gets one line per event. Ctrl-C writes the summary and re-raises."""
    scheduler = check_scheduler(scheduler)
    if n_workers < 1:
        raise ParameterError(f"`n_workers` must be >= 1, got {n_workers}.")
    for job in jobs:
        if scheduler is not None and job.option("dask_scheduler") is not None:
            raise ParameterError(f"{job.source}: job {job.name!r} sets `dask_scheduler`, but the list itself runs on "
                                 "Dask: its jobs are the tasks there (leave `dask_scheduler` to lists run locally).")
    summary_dir = Path(summary_dir)
    summary_dir.mkdir(parents=True, exist_ok=True)
    outcomes = {j.name: JobOutcome(j.name, "pending", "not finished", j.output_dir) for j in jobs}
    where = f"Dask ({scheduler})" if scheduler else f"this machine, {n_workers} at a time"
    meta = {"job_list": jobs[0].source if jobs else None, "executor": where, "n_workers": n_workers}
    tally = _Tally(len(jobs), n_workers, progress)
    tally.tell(f"jobs: {len(jobs)} from {meta['job_list']} on {where}")
    write_summary(summary_dir, list(outcomes.values()), meta, 0.0)
    env_vars = client_env()  # a Dask worker's environment is not this one (core.executors)
    with job_executor(n_workers, scheduler) as pool:
        # Dask keys name the job (dashboard, logs) and are new each run (a key still known would not be rerun).
        futures = {pool.submit(run_job_process, job, env_vars,
                               **({"key": f"sportreg-job-{job.name}-{uuid.uuid4().hex[:8]}"} if scheduler else {})):
                   job for job in jobs}
        tally.line()
        try:
            for fut in as_completed(futures):
                job = futures[fut]
                try:
                    outcome = fut.result()
                except Exception as exc:  # the task itself failed (every retry): a status, the list goes on
                    log.error("job %s: its task failed: %r", job.name, exc)
                    outcome = JobOutcome(job.name, "failed", f"the job's task failed: {type(exc).__name__}: {exc}",
                                         job.output_dir)
                outcomes[job.name] = outcome
                tally.finished(outcome)
                write_summary(summary_dir, list(outcomes.values()), meta, time.perf_counter() - tally.t0)
        except KeyboardInterrupt:
            for fut in futures:
                fut.cancel()
            for name, outcome in outcomes.items():
                if outcome.status == "pending":
                    outcomes[name] = dataclasses.replace(outcome, status="interrupted", message=(
                        "the job list was interrupted: run it again to resume (finished stages are cached)."))
            write_summary(summary_dir, list(outcomes.values()), meta, time.perf_counter() - tally.t0)
            raise
    return list(outcomes.values())


def write_summary(summary_dir, outcomes, meta, wall_s):
    """``jobs_summary.json`` (counts, executor, every job) and ``jobs_summary.csv`` (one row a job), atomically."""
    counts = {s: sum(o.status == s for o in outcomes) for s in ("ok", "failed", "interrupted", "pending")}
    atomic_write_json(Path(summary_dir) / SUMMARY_JSON, {**meta, "wall_s": round(wall_s, 2), "counts": counts,
                                                         "jobs": [o.row() for o in outcomes]})
    columns = ["name", "status", "exit_code", "wall_s", "cpu_s", "failed_stage", *HEADLINE_KEYS, "message", "output_dir"]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, columns, lineterminator="\n")
    writer.writeheader()
    for o in outcomes:
        writer.writerow({k: "" if v is None else v for k, v in o.row().items()})
    atomic_write_text(Path(summary_dir) / SUMMARY_CSV, buf.getvalue())


def exit_status(outcomes):
    """The job list's exit status: 0 all ok, 130 interrupted, else 2."""
    statuses = {o.status for o in outcomes}
    if statuses <= {"ok"}:
        return 0
    return 130 if "interrupted" in statuses else 2
