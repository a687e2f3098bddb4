"""Session-wide settings of the test process, which is a caller like the command-line tools:
it holds BLAS and torch to one thread (:func:`memcosim.cli.limited_threads`), as the tools do,
so that the library code under test runs as it runs from them."""

from __future__ import annotations

from collections.abc import Iterator

import numpy  # noqa: F401  (loaded first, so that its BLAS pool is held)
import pytest
import torch  # noqa: F401  (loaded first, so that its pool is held)

from memcosim.cli import limited_threads


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> Iterator[None]:
    with limited_threads(1):
        yield
