"""The benchmarks of ``vispos bench``: each times one capability side by side with its yardstick in one run
(medians of interleaved repeats) and writes JSON (docs/benchmarks.md)."""
