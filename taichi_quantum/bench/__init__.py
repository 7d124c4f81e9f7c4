"""The benchmarks (``python -m taichi_quantum.bench``): ``harness`` (timing, result rows, the triad
bound, engine-vs-NumPy runs), ``baselines`` (the NumPy physics), ``workloads`` (the worlds timed),
``doc`` (tables and docs/benchmarks.md from ``benchmarks_template.md``), ``__main__`` (the command
line). The scene rows come from ``python -m scenes.bench``, run as a subprocess."""
