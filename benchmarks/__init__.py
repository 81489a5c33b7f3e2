"""The project's benchmarks (``python -m benchmarks`` / ``make bench``): each prints ratios measured side by side."""
