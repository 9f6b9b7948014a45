"""The one error type for a format that is wrong, naming where and what."""
from __future__ import annotations


class SchemaError(ValueError):
    """A document does not match its format.

    Parameters
    ----------
    source:
        The file (or other origin) of the document, as a user would find it.
    field:
        A dotted path to the offending field (``"left.K"``), or ``""`` for the
        document as a whole.
    message:
        What is wrong, in words.
    """

    def __init__(self, source: str, field: str, message: str):
        self.source = str(source)
        self.field = field
        self.message = message
        where = f"{self.source}: {field}" if field else self.source
        super().__init__(f"{where}: {message}")
