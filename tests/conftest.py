"""Shared pytest configuration: markers, and a private cache folder per test session."""

from __future__ import annotations

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    # Tiny networks on a 2-core machine run fastest on one thread (and tests in
    # parallel processes do not fight over cores).
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    config.addinivalue_line("markers", "dask: starts a Dask LocalCluster on 127.0.0.1")
    config.addinivalue_line("markers", "slow: trains small networks (seconds)")


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep synthetic data and BCR references out of the user's ~/.cache."""
    if "VPRSEARCH_CACHE" not in os.environ:
        os.environ["VPRSEARCH_CACHE"] = str(tmp_path_factory.mktemp("vprsearch-cache"))
