"""Many drives at once: every drive of a dataset through a run's estimators, as independent tasks on Dask.

    tasks = dataset_tasks(["runs/drives"], cfg, out="runs/dataset")    # a folder of drives, or drives
    result = run_dataset(tasks, workers=2)                             # or scheduler="tcp://HOST:8786"
    print(format_summary(result))

Each drive is one task: :func:`geoloc.experiment.drive_run.run_on_drive` (registered in the closed loop when the
drive has frames and aerial tiles, else on its own measurements), written as ``geoloc compare`` writes it. Tasks
run in Dask worker processes, one thread each: local workers (``distributed.LocalCluster``) by default, or the
workers of a running cluster when a scheduler address is given (every worker must see the drive and output paths
and have geoloc installed). A worker process imports torch and the model once and runs one drive after another.

Artifacts: one folder per drive, ``OUT/<drive>-<key>``, where ``key`` hashes everything that decides the drive's
results: the effective configs, the registration mode and method, the model file's content, the tile folder, the
second pass and the torch threads (hloc's rule: a cached artifact is named by its config). A folder is complete
when its manifest (``geoloc_run.json``, written last by :mod:`geoloc.io.run_folder`) is there with that key, so a
rerun skips finished drives and a changed config writes new folders beside the old ones. A drive that fails is
reported with its error and leaves no folder; the others go on.

Results do not depend on the number of workers: each task sets torch's thread count (``torch_threads``, default
1), since single rural drives are chaotic at the level of floating-point summation order (README, "Reproducing").
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from geoloc.experiment.configs import RunConfigs
from geoloc.memory import peak_rss_mb

__all__ = [
    "DriveTask",
    "DriveOutcome",
    "DatasetResult",
    "SUMMARY_KEYS",
    "find_drives",
    "drive_name",
    "dataset_tasks",
    "run_drive_task",
    "run_dataset",
    "format_summary",
]

log = logging.getLogger(__name__)

#: the figures of each estimator row kept in a drive's outcome (from its comparison.json)
SUMMARY_KEYS = ("ape_mean_m", "ape_rmse_m", "ape_max_m", "yaw_mean_deg", "tracked", "runtime_s")
#: the per-drive JSON (as ``geoloc compare``)
RESULT_JSON = "comparison.json"
#: the environment of local worker processes: one thread per numeric library (a worker is one core)
WORKER_ENVIRONMENT = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


@dataclass(frozen=True)
class DriveTask:
    """One drive of a dataset run (picklable: it travels to a worker).

    Attributes:
        drive: the drive folder.
        sequence: the KITTI-360 sequence, or None.
        out_dir: the drive's artifact folder (``OUT/<drive>-<key>``).
        key: the hash of what decides the results (the folder name's suffix; recorded in its manifest).
        cfg: the run's configs.
        mode: ``auto``, ``loop`` or ``drive`` (geoloc.experiment.drive_run).
        tiles: the aerial tile folder, or None for ``DRIVE/aerial``.
        model: the registration model file, ``untrained``, or None for the shipped one.
        method: ``learned`` or ``ncc``.
        second_pass: batch re-registers around its trajectory (loop mode).
        torch_threads: torch's threads in the task.
    """

    drive: str
    sequence: str | None
    out_dir: str
    key: str
    cfg: RunConfigs
    mode: str = "auto"
    tiles: str | None = None
    model: str | None = None
    method: str = "learned"
    second_pass: bool = True
    torch_threads: int = 1

    @property
    def name(self) -> str:
        return drive_name(self.drive, self.sequence)


@dataclass(frozen=True)
class DriveOutcome:
    """What one task gave.

    Attributes:
        name: the drive (folder name, and sequence).
        out_dir: its artifact folder.
        status: ``done`` (run now), ``skipped`` (finished by an earlier run with the same key) or ``failed``.
        elapsed_s: wall time of the task in its worker.
        rows: per estimator row, :data:`SUMMARY_KEYS` (empty when failed).
        mode: the registration mode that ran (``loop``, ``drive``, ``cached``), or None.
        error: one line, when failed.
        worker: where it ran (the worker's address, or ``local``).
        peak_rss_mb: the peak resident memory of the process that ran it so far, MB (Linux and macOS; 0 elsewhere).
        cpu_s: CPU time of the process during the task, every thread (above ``elapsed_s``: more than one core).
    """

    name: str
    out_dir: str
    status: str
    elapsed_s: float
    rows: dict = field(default_factory=dict)
    mode: str | None = None
    error: str | None = None
    worker: str = "local"
    peak_rss_mb: float = 0.0
    cpu_s: float = 0.0


@dataclass(frozen=True)
class DatasetResult:
    """A dataset run.

    Attributes:
        outcomes: one per task, in the tasks' order.
        wall_s: wall time from the first submission to the last result (cluster start-up excluded).
        startup_s: the time to start the local cluster or connect to the scheduler.
        workers: the number of workers the tasks ran on (0: in this process).
        scheduler: the scheduler's address (None for in-process runs).
    """

    outcomes: tuple[DriveOutcome, ...]
    wall_s: float
    startup_s: float
    workers: int
    scheduler: str | None

    def counts(self) -> dict[str, int]:
        return {s: sum(o.status == s for o in self.outcomes) for s in ("done", "skipped", "failed")}

    def to_dict(self) -> dict:
        """JSON-ready: the outcomes, the counts, the per-row means over the drives that have the row."""
        rows = sorted({r for o in self.outcomes for r in o.rows})
        mean = {}
        for r in rows:
            vals = [o.rows[r] for o in self.outcomes if r in o.rows]
            mean[r] = {"drives": len(vals), "tracked_drives": sum(bool(v["tracked"]) for v in vals)}
            for k in ("ape_mean_m", "ape_rmse_m", "ape_max_m"):
                mean[r][k] = sum(v[k] for v in vals) / len(vals)
        return {
            "workers": self.workers,
            "scheduler": self.scheduler,
            "wall_s": self.wall_s,
            "startup_s": self.startup_s,
            "counts": self.counts(),
            "mean": mean,
            "drives": [dataclasses.asdict(o) for o in self.outcomes],
        }


# ---------------------------------------------------------------- tasks


def find_drives(paths: Sequence[str | Path]) -> list[tuple[str, str | None]]:
    """The drives named by ``paths``: each path is a drive folder, a KITTI-360 root (each of its sequences) or a
    folder of drives (each subfolder that is one, in name order).

    Returns:
        (folder, sequence or None) per drive.

    Raises:
        FileNotFoundError: a path that does not exist.
        ValueError: a folder that is neither a drive nor holds one; no drive at all.
    """
    from geoloc.io.drive import kitti360_sequences

    out: list[tuple[str, str | None]] = []
    for p in map(Path, paths):
        if not p.is_dir():
            raise FileNotFoundError(f"{p}: no such folder" + (" (it is a file)" if p.exists() else ""))
        layout = _layout(p)
        if layout is None:
            subs = [(str(q), None) for q in sorted(p.iterdir()) if q.is_dir() and not q.name.startswith(".")
                    and _layout(q) is not None]  # fmt: skip
            if not subs:
                raise ValueError(f"{p}: neither a drive folder nor a folder of drives (no subfolder is a drive)")
            out.extend(subs)
        elif layout == "kitti360" and len(sequences := kitti360_sequences(p)) > 1:
            out.extend((str(p), s) for s in sequences)  # a root with one sequence is that drive
        else:
            out.append((str(p), None))
    if not out:
        raise ValueError("no drive given")
    return out


def drive_name(drive: str | Path, sequence: str | None = None) -> str:
    """A drive's name in a dataset: its folder's, and ``_<sequence>`` for one sequence of a KITTI-360 root."""
    return Path(drive).name + (f"_{sequence}" if sequence else "")


def _layout(path: Path) -> str | None:
    """The drive layout of a folder, or None when it is not a drive."""
    from geoloc.io.drive import detect_layout

    try:
        return detect_layout(path)
    except ValueError:
        return None


def _model_digest(model: str | None) -> str:
    """The content hash of the registration model file (``untrained`` and ``ncc`` stand for themselves)."""
    if model == "untrained":
        return model
    from geoloc.model.registration import default_model_path

    path = Path(model) if model is not None else default_model_path()
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def task_key(cfg: RunConfigs, **options) -> str:
    """The first 10 hex digits of the SHA-256 of the effective configs and ``options`` (JSON, sorted keys)."""
    text = json.dumps({"configs": dataclasses.asdict(cfg), **options}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def dataset_tasks(
    paths: Sequence[str | Path],
    cfg: RunConfigs,
    out: str | Path,
    *,
    mode: str = "auto",
    tiles: str | None = None,
    model: str | None = None,
    method: str = "learned",
    second_pass: bool = True,
    torch_threads: int = 1,
) -> list[DriveTask]:
    """One task per drive of ``paths`` (:func:`find_drives`), its folder under ``out`` named by its key.

    Raises:
        ValueError: two drives of the same name (their folders would collide), bad options.
    """
    from geoloc.experiment.drive_run import MODES

    if mode not in MODES or mode == "cached":
        raise ValueError(f"registration mode {mode!r}: expected one of auto, loop, drive")
    if torch_threads < 1:
        raise ValueError(f"torch_threads={torch_threads}: expected at least 1")
    digest = "ncc" if method == "ncc" else _model_digest(model)
    drives = find_drives(paths)
    tasks, seen = [], {}
    for drive, sequence in drives:
        name = drive_name(drive, sequence)
        if name in seen:
            raise ValueError(f"two drives named {name!r} ({seen[name]} and {drive}): their folders would collide")
        seen[name] = drive
        key = task_key(cfg, mode=mode, tiles=tiles and str(Path(tiles).resolve()), model=digest, method=method,
                       second_pass=second_pass, torch_threads=torch_threads, sequence=sequence)  # fmt: skip
        tasks.append(DriveTask(drive, sequence, str(Path(out) / f"{name}-{key}"), key, cfg, mode, tiles, model,
                               method, second_pass, torch_threads))  # fmt: skip
    return tasks


def _rows(result: dict) -> dict:
    return {label: {k: row.get(k) for k in SUMMARY_KEYS} for label, row in result.get("estimators", {}).items()}


def _finished(task: DriveTask) -> dict | None:
    """The JSON of a folder an earlier run with the same key completed, else None."""
    from geoloc.io.run_folder import MANIFEST

    out = Path(task.out_dir)
    try:
        manifest = json.loads((out / MANIFEST).read_text())
        if manifest.get("dataset_key") != task.key:
            return None
        return json.loads((out / RESULT_JSON).read_text())
    except (OSError, ValueError):
        return None


def run_drive_task(task: DriveTask) -> DriveOutcome:
    """Runs one task (in a worker or in this process); never raises for a failing drive: the outcome says why."""
    t0, c0 = time.perf_counter(), time.process_time()
    worker = _worker_name()
    done = _finished(task)
    if done is not None:
        return DriveOutcome(task.name, task.out_dir, "skipped", time.perf_counter() - t0, _rows(done),
                            done.get("registration"), worker=worker)  # fmt: skip
    try:
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(task.torch_threads)  # restored below: in this process the caller's setting stays
        try:
            res, result = _run_into_folder(task)
        finally:
            torch.set_num_threads(threads)
    except Exception as e:  # a failed drive is an outcome; the others go on
        text = " ".join(str(e).split())
        log.error("%s: failed: %s: %s", task.name, type(e).__name__, text)
        return DriveOutcome(task.name, task.out_dir, "failed", time.perf_counter() - t0,
                            error=f"{type(e).__name__}: {text}", worker=worker, peak_rss_mb=peak_rss_mb(),
                            cpu_s=time.process_time() - c0)  # fmt: skip
    return DriveOutcome(task.name, task.out_dir, "done", time.perf_counter() - t0, _rows(result), res.mode,
                        worker=worker, peak_rss_mb=peak_rss_mb(), cpu_s=time.process_time() - c0)  # fmt: skip


def _run_into_folder(task: DriveTask) -> tuple:
    """Runs the drive into its folder, written aside and committed whole (geoloc.io.run_folder); returns the
    DriveRun and its JSON dict."""
    from geoloc.experiment.drive_run import run_on_drive, write_drive_run
    from geoloc.io.drive import open_drive
    from geoloc.io.run_folder import output_folder

    with output_folder(task.out_dir, "geoloc dataset") as folder:
        drive = open_drive(task.drive, task.sequence)
        res = run_on_drive(drive, task.cfg, task.mode, tiles=task.tiles, model=task.model, method=task.method,
                           second_pass=task.second_pass)  # fmt: skip
        result = write_drive_run(folder.staging, res, RESULT_JSON, {"command": "dataset", "key": task.key})
        folder.commit({"drive": task.drive, "sequence": task.sequence, "dataset_key": task.key,
                       "registration": res.mode})  # fmt: skip
    return res, result


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "local"


# ---------------------------------------------------------------- the engine


def run_dataset(
    tasks: Sequence[DriveTask],
    workers: int = 1,
    scheduler: str | None = None,
    on_outcome: Callable[[DriveOutcome], None] | None = None,
) -> DatasetResult:
    """Runs the tasks on Dask.

    Args:
        tasks: from :func:`dataset_tasks`.
        workers: local worker processes (one thread each) when no scheduler is given; 0 runs the tasks one after
            another in this process, without Dask.
        scheduler: the address of a running Dask scheduler (``tcp://HOST:8786``): its workers run the tasks.
        on_outcome: called with each outcome as it arrives (progress), in completion order.

    Returns:
        The outcomes in the tasks' order.
    """
    if workers < 0:
        raise ValueError(f"workers={workers}: expected 0 (in this process) or more")
    report = on_outcome or (lambda o: None)
    if scheduler is None and workers == 0:
        t0 = time.perf_counter()
        outcomes = []
        for t in tasks:
            outcomes.append(run_drive_task(t))
            report(outcomes[-1])
        return DatasetResult(tuple(outcomes), time.perf_counter() - t0, 0.0, 0, None)

    from distributed import Client, LocalCluster, as_completed

    logging.getLogger("distributed").setLevel(max(logging.WARNING, logging.getLogger().level))  # no start-up chatter
    t_start = time.perf_counter()
    cluster = None
    if scheduler is None:
        import dask

        # Dask's nanny starts workers with one thread per numeric library (kept) and MALLOC_TRIM_THRESHOLD_=65536
        # (left out: glibc then returns every large numpy temporary to the system, and a drive took 51 s instead
        # of 37 s here)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": dict(WORKER_ENVIRONMENT)}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.WARNING)  # fmt: skip
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        n_workers = len(client.scheduler_info()["workers"])
        address = client.scheduler.address
        startup_s = time.perf_counter() - t_start
        t0 = time.perf_counter()
        # pure=False: a rerun is a new computation; the skip decision is the task's, from its folder
        futures = {client.submit(run_drive_task, t, pure=False): i for i, t in enumerate(tasks)}
        outcomes: list[DriveOutcome | None] = [None] * len(tasks)
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                outcome = fut.result()
            except Exception as e:  # the worker died (memory, a crash), or the task could not be sent
                t = tasks[i]
                text = " ".join(str(e).split())
                outcome = DriveOutcome(t.name, t.out_dir, "failed", float("nan"), error=f"{type(e).__name__}: {text}")
            outcomes[i] = outcome
            report(outcome)
        wall_s = time.perf_counter() - t0
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return DatasetResult(tuple(o for o in outcomes if o is not None), wall_s, startup_s, n_workers, address)


def format_summary(result: DatasetResult) -> str:
    """The table across drives: per drive its status, time and each row's mean APE (``*`` lost), then the
    means."""
    rows = sorted({r for o in result.outcomes for r in o.rows}, key=_row_order)
    head = f"{'drive':28s}{'status':>9s}{'time s':>9s}" + "".join(f"{r:>16s}" for r in rows)
    lines = [head, "-" * len(head)]
    for o in result.outcomes:
        cells = "".join(
            f"{o.rows[r]['ape_mean_m']:15.3f}{' ' if o.rows[r]['tracked'] else '*'}" if r in o.rows else f"{'-':>16s}"
            for r in rows
        )
        lines.append(f"{o.name:28s}{o.status:>9s}{o.elapsed_s:9.1f}{cells}")
        if o.error:
            lines.append(f"    {o.error}")
    summary = result.to_dict()
    lines.append(f"{'mean APE m':46s}" + "".join(f"{summary['mean'][r]['ape_mean_m']:15.3f} " for r in rows))
    c = result.counts()
    where = f"on {result.workers} workers at {result.scheduler}" if result.scheduler else "in this process"
    lines.append(f"{len(result.outcomes)} drives: {c['done']} run, {c['skipped']} skipped (finished before), "
                 f"{c['failed']} failed; {result.wall_s:.1f} s {where} (* = lost)")  # fmt: skip
    return "\n".join(lines)


def _row_order(label: str) -> tuple[int, str]:
    from geoloc.experiment.runs import estimator_rows

    order = list(estimator_rows())
    return (order.index(label) if label in order else len(order), label)
