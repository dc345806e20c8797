"""Benchmarks against ground truth: jobs (dataset -> CLI steps -> scores), batch runs with resume, reports."""
