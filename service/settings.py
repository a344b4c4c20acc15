"""Service settings, read from ``MROBOT_*`` environment variables (pydantic-settings)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["ENV_HELP", "Settings"]


class Settings(BaseSettings):
    """Configuration of the API process (and, later, its embedded worker)."""

    model_config = SettingsConfigDict(env_prefix="MROBOT_", extra="ignore")

    data_dir: Path = Field(default=Path("./mrobot-data"), description="results, bags, queue file")
    queue_url: str | None = Field(
        default=None, description="redis://... for a shared queue; unset: SQLite under the data dir"
    )
    api_token: SecretStr | None = Field(
        default=None,
        description="when set, every /v1 request needs 'Authorization: Bearer <token>'",
    )
    max_targets: int = Field(
        default=50_000, ge=1, description="most IK targets / FK rows per request"
    )
    max_body_bytes: int = Field(
        default=16 * 1024 * 1024, ge=1024, description="largest request body [bytes]"
    )
    log_level: Literal["critical", "error", "warning", "info", "debug", "trace"] = "info"
    workers: int = Field(default=1, ge=1, le=256, description="uvicorn worker processes")
    embedded_worker: bool = Field(
        default=True, description="run the job queue consumer inside 'mrobot serve'"
    )


ENV_HELP = """\
environment (pydantic-settings, prefix MROBOT_):
  MROBOT_DATA_DIR        data directory (default ./mrobot-data); must be writable for /readyz
  MROBOT_QUEUE_URL       job queue: redis://host:6379/0; unset = SQLite under the data dir
  MROBOT_API_TOKEN       when set, /v1 requests need 'Authorization: Bearer <token>'
  MROBOT_MAX_TARGETS     most IK targets / FK joint rows per request (default 50000; 413 above)
  MROBOT_MAX_BODY_BYTES  largest request body in bytes (default 16777216; 413 above)
  MROBOT_LOG_LEVEL       critical|error|warning|info|debug|trace (default info)
  MROBOT_WORKERS         uvicorn worker processes (default 1; --workers overrides)
  MROBOT_EMBEDDED_WORKER run the job consumer inside 'serve' (default true; --no-worker = false)
"""
