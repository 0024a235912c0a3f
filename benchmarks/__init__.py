"""wtrack's benchmarks (timings live here, never in tests); run ``python -m benchmarks --help`` from the checkout."""
