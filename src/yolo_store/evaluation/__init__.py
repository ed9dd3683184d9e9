"""Scoring and reports: map quality against ground truth, lifting spread, timing, the demo report."""
