"""hybavg's benchmarks: ``python -m benchmarks`` prints one table from one run (see __main__.py);
the bench_*.py scripts measure single aspects."""
