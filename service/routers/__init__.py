"""One APIRouter per route family."""

from service.routers import fk, health, ik, jobs, robots

__all__ = ["fk", "health", "ik", "jobs", "robots"]
