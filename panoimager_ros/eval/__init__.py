"""Evaluation: metrics, the benchmark harness, LPIPS, the COLMAP baseline, plots, every bench_* entry."""
