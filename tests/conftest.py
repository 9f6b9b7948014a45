"""Shared by every test folder: this file puts ``tests/`` on the import path,
so ``contract_examples`` can be imported from any of them."""
