"""Test helpers: the regression-gate assertions for a user's own pytest suite (:mod:`.asserts`)
and a small analytic pick-and-place episode generator with no physics (:mod:`.toy`)."""

from watchdog.testing.asserts import (
    assert_detector_not_worse,
    assert_no_regression,
    assert_not_worse_than,
)

__all__ = ["assert_detector_not_worse", "assert_no_regression", "assert_not_worse_than"]
