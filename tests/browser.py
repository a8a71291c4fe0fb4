"""Headless Chromium for the browser tests: where it is, and what happens when it is not there.

Under CI (``CI=true``, as `.ci/run` runs) a missing Chromium fails the test: CI installs it, so its
absence is a broken setup, not a reason to pass quietly. Elsewhere the test is skipped with the reason."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from playwright.sync_api import Page, sync_playwright

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking"]


WHY = "needs Chromium on PATH (apt-get install chromium)"


def find_chromium() -> str | None:
    """The chromium executable on PATH, or None outside CI; under CI its absence fails the test."""
    path = shutil.which("chromium")
    if path is None and os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true: {WHY}")
    return path


@contextmanager
def browser_page(executable: str | None = None) -> Iterator[Page]:
    """A fresh page of a headless Chromium, closed afterwards; skips (fails under CI) without Chromium."""
    executable = executable or find_chromium()
    if executable is None:
        pytest.skip(WHY)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=ARGS)
        try:
            yield browser.new_page()
        finally:
            browser.close()
