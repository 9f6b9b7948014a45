"""Shared by every test folder: this file puts ``tests/`` on the import path,
so ``contract_examples`` can be imported from any of them."""

from s3server import s3_store  # noqa: E402,F401  (a fixture for every test folder)

import pytest  # noqa: E402

#: Whole files that run processes, kill them or talk to an object store:
#: what `make test-fast` leaves out (`-m "not slow"`); `make test` and CI run
#: everything. A single test elsewhere opts in with ``@pytest.mark.slow``.
SLOW_FILES = {
    "tests/flows/test_kill.py",          # SIGKILL at every rename, then resume
    "tests/flows/test_faults.py",        # disk full, killed workers, garbage chunks
    "tests/flows/test_object_store.py",  # moto's S3 server on loopback
    "tests/flows/test_reprocess.py",     # the nightly job over an archive
    "tests/flows/test_learn.py",         # training and evaluating models
    "tests/flows/test_cli_process.py",   # every main command as its own process, SIGINT
    "tests/flows/test_partial.py",       # two simulated lots, a golden and three parts run
    "tests/flows/test_part.py",          # a simulated lot's golden, run and rerun by the CLI
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        if path in SLOW_FILES or "[s3]" in item.nodeid or "subprocess" in item.keywords:
            item.add_marker(pytest.mark.slow)
