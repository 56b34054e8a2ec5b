"""Shared pytest setup: make `radioptimization_addon` importable from the repo root."""

import sys
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))


@pytest.fixture
def rng() -> np.random.Generator:
    """A deterministic random generator, fresh for each test."""
    return np.random.default_rng(0)


@pytest.fixture
def count_calls(monkeypatch):
    """``count_calls(obj, "name")`` wraps obj.name for the rest of the test and returns the list of its
    calls (one entry per call)."""

    def install(obj, name):
        calls = []
        original = getattr(obj, name)

        def counting(*args, **kwargs):
            calls.append(1)
            return original(*args, **kwargs)

        monkeypatch.setattr(obj, name, counting)
        return calls

    return install
