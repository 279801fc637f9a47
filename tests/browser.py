"""Headless Chromium for the page tests (the HTML report, the operator page): one helper finds
Debian's browser, one set of flags keeps it offline (nothing but the page under test is
fetched; without them it dials Google's hosts at every start)."""

from __future__ import annotations

import os
import shutil

import pytest

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def find_chromium() -> str | None:
    names = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
    chosen = os.environ.get("CHROMIUM")  # a browser elsewhere than on PATH
    return next(filter(None, map(shutil.which, (chosen,) if chosen else names)), None)


def require_chromium() -> str:
    """The Chromium binary (``make test`` installs Debian's as root). Missing, the test skips
    saying so, except in CI, where it must run."""
    found = find_chromium()
    if found is None:
        message = "Chromium is not installed: apt-get install chromium (make test does, as root)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return found
