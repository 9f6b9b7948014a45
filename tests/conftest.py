"""Shared by every test folder: this file puts ``tests/`` on the import path,
so ``contract_examples`` can be imported from any of them."""

from s3server import s3_store  # noqa: E402,F401  (a fixture for every test folder)
