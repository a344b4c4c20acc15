"""Experiment batches as jobs: the huey queue (SQLite embedded, Redis to scale out),
crash-safe worker tasks, job files, results and bag export.

:mod:`~jobs.manager` is the API side, :mod:`~jobs.consumer` the worker side,
:mod:`~jobs.store` the file layout, :mod:`~jobs.reaper` the recovery of lost work.
"""

from jobs.config import JobConfig, default_workers
from jobs.errors import (
    ActiveJobsLimitError,
    JobError,
    JobStateError,
    QueueUnavailableError,
    UnknownJobError,
)
from jobs.store import JOB_ID_PATTERN, JobStatus, JobStore, is_job_id

__all__ = [
    "JOB_ID_PATTERN",
    "ActiveJobsLimitError",
    "JobConfig",
    "JobError",
    "JobStateError",
    "JobStatus",
    "JobStore",
    "QueueUnavailableError",
    "UnknownJobError",
    "default_workers",
    "is_job_id",
]
