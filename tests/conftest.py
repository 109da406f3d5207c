"""Shared fixtures."""
import shutil
import warnings

import pytest


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory):
    """The three built-in synthetic AOIs, `tiny` preset, seed 0, generated once per session."""
    from bench.synthetic import generate

    root = tmp_path_factory.mktemp("syn_tiny")
    generate(root, preset="tiny", seed=0)
    return root


@pytest.fixture
def tiny_copy(tiny_root, tmp_path):
    """A private, writable copy of the tiny dataset (for corrupting it)."""
    dst = tmp_path / "data"
    shutil.copytree(tiny_root, dst)
    return dst


@pytest.fixture(autouse=True)
def _quiet_georef_warnings():
    import rasterio

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        yield
