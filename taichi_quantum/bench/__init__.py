"""The benchmarks (``python -m taichi_quantum.bench``): ``harness`` (timing, result rows, the triad
bound, the bare kernel launch, engine-vs-NumPy-and-peers runs), ``baselines`` (the NumPy physics),
``workloads`` (the worlds timed, the launch overhead), ``peers`` (optional peers on the same start
states: ``warp_peers``, Warp on the CPU when ``warp-lang`` is installed, and ``hand_taichi``, a plain
Taichi kernel set), ``doc`` (tables and docs/benchmarks.md from ``benchmarks_template.md``),
``__main__`` (the command line). The scene rows come from ``python -m scenes.bench``, run as a
subprocess."""
