"""Shared pytest fixtures: TestClients over the app with settings overrides."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from service.app import create_app
from service.catalog import RobotCatalog
from service.settings import Settings
from service.warmup import warm_kernels
from tests.api_helpers import ClientFactory


@pytest.fixture(scope="session")
def kernels_ready() -> None:
    """The kernels compiled before the first app starts (:mod:`service.warmup`), so that
    the fast path answers the small requests of every API test from the start."""
    warm_kernels(RobotCatalog())


@pytest.fixture
def make_client(tmp_path: Path, kernels_ready: None) -> Iterator[ClientFactory]:
    """A factory of TestClients over apps with settings overrides (data dir under tmp_path)."""
    clients: list[TestClient] = []

    def factory(**overrides: Any) -> TestClient:
        overrides.setdefault("data_dir", tmp_path / "data")
        client = TestClient(create_app(Settings(**overrides)))
        client.__enter__()
        clients.append(client)
        return client

    yield factory
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client: ClientFactory) -> TestClient:
    """A TestClient over an app with default settings and no token."""
    return make_client()


@pytest.fixture
def api(make_client: ClientFactory) -> TestClient:
    """A TestClient with no embedded consumer (jobs stay queued unless a test runs them)."""
    return make_client(embedded_worker=False)
