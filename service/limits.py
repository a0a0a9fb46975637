"""Every size limit of stored names and ids, defined once.

The API schemas, the command line and the store all read these, so a collection made by one of
them is usable through the others. The lengths are the widths of the database columns.

>>> is_valid_id("0" * 32), is_valid_id("0" * 31)
(True, False)
>>> is_valid_collection("a" * COLLECTION_MAX_LEN), is_valid_collection("a" * 101)
(True, False)
"""

from __future__ import annotations

import re
from typing import Any

#: Length of a mesh or job id (a uuid4 in hex).
ID_LEN = 32
#: Length of a sha256 in hex.
SHA_LEN = 64
#: Longest collection name.
COLLECTION_MAX_LEN = 100
#: Longest mesh name and class label.
NAME_MAX_LEN = 255
#: Most neighbours one query of the store returns (``phasedna query -k``).
MAX_NEIGHBORS = 1000
#: Most meshes in one page of the store's listing.
MAX_PAGE = 1000
#: Most neighbours one HTTP request asks for (``k`` of the neighbours and search routes).
API_MAX_NEIGHBORS = 100
#: Largest page of ``GET /v1/meshes``.
API_MAX_PAGE = 500

#: A mesh or job id: 32 lower-case hex digits.
ID_PATTERN = rf"^[0-9a-f]{{{ID_LEN}}}$"
#: A collection name: letters, digits, ``.``, ``_``, ``-``, starting with a letter or digit.
COLLECTION_PATTERN = rf"^[A-Za-z0-9][A-Za-z0-9._-]{{0,{COLLECTION_MAX_LEN - 1}}}$"

ID_RE = re.compile(ID_PATTERN)
COLLECTION_RE = re.compile(COLLECTION_PATTERN)

#: How a valid collection name is spelled, for error messages.
COLLECTION_RULE = (
    f"1-{COLLECTION_MAX_LEN} letters, digits, '.', '_' or '-', starting with a letter or digit"
)


def is_valid_id(value: Any) -> bool:
    """True for a well-formed mesh or job id (32 lower-case hex digits)."""
    return isinstance(value, str) and ID_RE.fullmatch(value) is not None


def is_valid_collection(value: Any) -> bool:
    """True for a well-formed collection name (see :data:`COLLECTION_RULE`)."""
    return isinstance(value, str) and COLLECTION_RE.fullmatch(value) is not None
