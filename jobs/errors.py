"""Exceptions raised by :mod:`jobs`; each carries what a transport needs to answer."""

from __future__ import annotations

__all__ = [
    "ActiveJobsLimitError",
    "JobError",
    "JobStateError",
    "QueueUnavailableError",
    "UnknownJobError",
]


class JobError(Exception):
    """Root of every exception raised by :mod:`jobs`."""


class UnknownJobError(JobError):
    """No job has this id.

    Attributes:
        job_id: the requested id.
    """

    def __init__(self, job_id: str) -> None:
        self.job_id = job_id
        super().__init__(f"unknown job '{job_id}'")


class JobStateError(JobError):
    """The job is not in a state that allows the call.

    Attributes:
        job_id: the job.
        status: its current status.
        action: what was asked (``"cancel"``, ``"bag"``).
    """

    def __init__(self, job_id: str, status: str, action: str, hint: str = "") -> None:
        self.job_id = job_id
        self.status = status
        self.action = action
        message = f"job '{job_id}' is {status}: cannot {action}"
        super().__init__(f"{message}; {hint}" if hint else message)


class ActiveJobsLimitError(JobError):
    """Too many jobs are queued or running.

    Attributes:
        active: jobs queued or running now.
        limit: the configured maximum.
    """

    def __init__(self, active: int, limit: int, *, setting: str = "MROBOT_MAX_ACTIVE_JOBS") -> None:
        self.active = active
        self.limit = limit
        super().__init__(
            f"{active} jobs are queued or running; the limit is {limit} (setting {setting}); "
            "retry when one has finished"
        )


class QueueUnavailableError(JobError):
    """The queue backend (Redis or the SQLite file) cannot be reached.

    Attributes:
        backend: ``"redis"`` or ``"sqlite"``.
    """

    def __init__(self, backend: str, reason: str) -> None:
        self.backend = backend
        super().__init__(f"job queue ({backend}) unavailable: {reason}")
