"""Property-based fuzzing of the parsers a user feeds: what every case must satisfy, and the case budget.

Every generated input either parses (the result is then checked for sanity) or raises the project's
error type (`occlusar.errors.OcclusarError`) with a one-line message; any other exception is a bug.
The files handed to a parser are checksummed before and after: parsing changes nothing of the user's.

Deterministic: hypothesis runs `derandomize=True` (the cases are a function of the test's code) with no
example database, so CI sees the same cases every run. The budget of a test is `examples(n)`: `n` in CI,
or OCCLUSAR_FUZZ_EXAMPLES=N for a longer campaign (`make fuzz`, also run by `make bench`; then the cases
are random, a different set each run: pytest's `--hypothesis-seed=S` repeats one, and a failure prints
the `@reproduce_failure` blob of its case).
"""

from __future__ import annotations

import hashlib
import os
from contextlib import contextmanager
from pathlib import Path

from hypothesis import HealthCheck, settings

from occlusar.errors import OcclusarError

CAMPAIGN = int(os.environ.get("OCCLUSAR_FUZZ_EXAMPLES", "0") or 0)

settings.register_profile(
    "occlusar-fuzz",
    derandomize=not CAMPAIGN,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
        HealthCheck.data_too_large,
        HealthCheck.function_scoped_fixture,
    ],
)
settings.load_profile("occlusar-fuzz")


def examples(n: int, share: float = 1.0) -> settings:
    """hypothesis settings running `n` cases (OCCLUSAR_FUZZ_EXAMPLES x `share` in a campaign: a test whose
    case runs a whole command takes a smaller share)."""
    return settings(max_examples=max(n, int(CAMPAIGN * share)) if CAMPAIGN else n)


class Checked:
    """What one case did: `value` (the parser's result) or `error` (its one-line message)."""

    def __init__(self):
        self.value = None
        self.error: str | None = None


@contextmanager
def one_line_or_value():
    """Run a parser call inside; an OcclusarError is kept (and checked to be one non-empty line), any
    other exception propagates and fails the case."""
    out = Checked()
    try:
        yield out
    except OcclusarError as e:
        msg = str(e)
        assert msg.strip(), f"{type(e).__name__} with an empty message"
        assert "\n" not in msg and "\r" not in msg, f"message of more than one line: {msg!r}"
        assert "Traceback" not in msg, msg
        out.error = msg


def parse(fn, *args, **kwargs) -> Checked:
    """fn(*args, **kwargs) under `one_line_or_value`."""
    with one_line_or_value() as c:
        c.value = fn(*args, **kwargs)
    return c


def digests(folder: Path) -> dict[str, str]:
    """sha256 of every file under `folder` (relative path -> digest)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@contextmanager
def untouched(folder: Path):
    """The files under `folder` are the same, byte for byte, after the block (none added or removed)."""
    before = digests(folder)
    yield
    assert digests(folder) == before, "the parser changed, added or removed a file of the user's"


def fresh_dir(root: Path, name: str = "case") -> Path:
    """An empty folder `root/name` (emptied when it exists): one per case, since hypothesis reuses the
    test's tmp_path for all its cases."""
    import shutil

    d = root / name
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    return d


def pytest_collection_modifyitems(config, items):
    """A hang fails the test: each fuzz test gets a time limit (120 s at the CI budget, a minute per
    hundred cases in a campaign)."""
    import pytest

    limit = 120 if not CAMPAIGN else max(120, CAMPAIGN * 60 // 100)
    for item in items:
        if "tests/fuzz/" in str(item.fspath).replace("\\", "/") and not item.get_closest_marker("timeout"):
            item.add_marker(pytest.mark.timeout(limit))
