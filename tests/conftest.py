"""Fixtures shared by the test modules."""

from __future__ import annotations

import dataclasses

import pytest


@pytest.fixture
def batches_in_process(monkeypatch):
    """Run the campaign executor's batches in this process; the list of
    ``(settings, number of batches)`` it was called with is returned to the test."""
    from lbmpc.campaign import executor

    seen = []
    real = executor.run_batches

    def spy(task, context, batches, *, settings=None, **kw):
        seen.append((settings, len(batches)))
        return real(task, context, batches,
                    settings=dataclasses.replace(settings, workers=0, scheduler=None), **kw)

    monkeypatch.setattr(executor, "run_batches", spy)
    return seen
