"""Test-wide settings: headless Qt, no user settings touched; shared fixtures."""

import os
import threading

import pytest
from helpers import write_colmap_model
from polling import poll

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


@pytest.fixture
def no_leaked_threads():
    """Fails the test if it leaves more threads running than it started with (3 s grace)."""
    baseline = threading.active_count()
    yield
    assert poll(lambda: threading.active_count() <= baseline, 3.0), threading.enumerate()


@pytest.fixture
def colmap_model(tmp_path):
    """``(model_dir, images_dir)`` of the hand-written COLMAP model in ``tests/helpers.py``."""
    return write_colmap_model(tmp_path)
