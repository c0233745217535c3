"""The live service the tests run against, from the environment.

``TTT_URL`` and ``TTT_TOKEN``: a running ``ttt serve`` and a (non-admin) token on it.
``TTT_TEST_RUN``: a ``ttt synth`` run directory (``manifest.json``, ``snapshot_000`` at z = 50,
``snapshot_001`` at z = 0). ``TTT_TEST_IMPORT_ROOT`` (optional): the server's
``--import-root`` directory, on this machine, for the in-place registration tests.

The project's test command (``tests/api/python_client.rs``) sets them all; by hand::

    ttt synth --grid 16 --outputs 50,0 --dir /tmp/run
    TTT_URL=http://127.0.0.1:8080 TTT_TOKEN=... TTT_TEST_RUN=/tmp/run pytest clients/python/tests
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import pytest

from tidal_torque import Client


def _env(name: str) -> str:
    value = os.environ.get(name)
    if not value:
        pytest.fail(f"{name} is not set: see clients/python/tests/conftest.py", pytrace=False)
    return value


@pytest.fixture(scope="session")
def client() -> Client:
    return Client(_env("TTT_URL"), _env("TTT_TOKEN"), progress=True)


@pytest.fixture(scope="session")
def run_dir() -> Path:
    run = Path(_env("TTT_TEST_RUN"))
    assert (run / "manifest.json").is_file(), f"{run} is not a `ttt synth` run"
    return run


@pytest.fixture(scope="session")
def import_root() -> Path:
    root = os.environ.get("TTT_TEST_IMPORT_ROOT")
    if not root:
        pytest.skip("TTT_TEST_IMPORT_ROOT is not set: the server has no import root")
    return Path(root)


@pytest.fixture
def name() -> str:
    """A simulation name no other test uses."""
    return f"py-{uuid.uuid4().hex[:12]}"


@pytest.fixture(scope="session")
def finished_job(client: Client, run_dir: Path) -> dict:
    """A succeeded job of the paper's analysis on the run."""
    sim = client.create_simulation(f"py-done-{uuid.uuid4().hex[:8]}", manifest=run_dir)
    client.upload(sim, run_dir, progress=False)
    return client.wait(client.submit(sim), poll=0.2, timeout=300, progress=False)
