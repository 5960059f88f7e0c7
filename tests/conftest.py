"""Shared fixtures. Every test uses a temporary cache so nothing touches ~/.cache/selfpose."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    # Built-in catalog objects are shared between tests through one session-wide cache
    # (building them is deterministic); tests that need an empty cache make their own.
    monkeypatch.setenv("SELFPOSE_CACHE", str(_session_cache(tmp_path_factory)))


_CACHE = {}


def _session_cache(tmp_path_factory):
    if "dir" not in _CACHE:
        _CACHE["dir"] = os.environ.get("SELFPOSE_TEST_CACHE") or str(tmp_path_factory.mktemp("selfpose-cache"))
    return _CACHE["dir"]


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    """One cache folder for the world tests of a session (``SELFPOSE_TEST_CACHE`` reuses one across sessions)."""
    path = Path(os.environ.get("SELFPOSE_TEST_CACHE") or tmp_path_factory.getbasetemp() / "selfpose-world-cache")
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="module")
def renderer():
    """The system's renderer for one test module (skips where no EGL driver is installed)."""
    from selfpose.render import Renderer, RendererUnavailable

    try:
        r = Renderer()
    except RendererUnavailable as err:  # pragma: no cover - machines without EGL
        pytest.skip(str(err))
    yield r
    r.release()
