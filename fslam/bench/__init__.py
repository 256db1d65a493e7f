"""``fslam bench``: benchmark suites whose result tables are committed under benchmarks/results/."""

from __future__ import annotations

from fslam.bench.suites import SUITES, run_suite

__all__ = ["SUITES", "run_suite"]
