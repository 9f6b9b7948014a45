"""Every format the product reads or writes, each with its version.

Nothing here touches the disk beyond parsing a document handed in (``storage``
owns the bytes); everything here knows a format's fields and their meaning.
"""
from schemas.errors import SchemaError

__all__ = ["SchemaError"]
