"""Shared fixtures: the shared datasets folder (tests using it skip cleanly when it is absent).

Tests that need ../shared/datasets take the `shared_datasets` fixture; they are marked `shared` here
(so `-m shared` runs just them, `-m "not shared"` leaves them out), and a test marked `shared` by hand
skips without the folder too.
"""

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"


@pytest.fixture(scope="session")
def cli():
    """`occlusar ARGS` for a test: cli(*args) -> exit code (in this process); cli.process(*args) ->
    CompletedProcess (a child process, its stdout and stderr). One runner for every test (tests/cli_runner.py)."""
    from tests.cli_runner import Cli

    return Cli()


@pytest.fixture(scope="session")
def shared_datasets() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared/datasets not present")
    return SHARED


@pytest.fixture(scope="module")
def cluster():
    """A Dask LocalCluster of 2 single-threaded worker processes, one per test module (skips without distributed)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as c:
        yield c


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "shared_datasets" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.shared)
        if item.get_closest_marker("shared") and not SHARED.is_dir():
            item.add_marker(pytest.mark.skip(reason="../shared/datasets not present"))
