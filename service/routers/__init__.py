"""One APIRouter per route family."""

from service.routers import fk, health, ik, robots

__all__ = ["fk", "health", "ik", "robots"]
