"""Fixtures of the study tests: a Dask cluster shared by the tests of a module."""
import pytest

from flexarm.orchestration.studies import sweep


@pytest.fixture(scope="module")
def client():
    """A client of a local cluster of 2 worker processes (one thread each), for the tests of one module."""
    with sweep.dask_client(workers=2) as client:
        yield client
