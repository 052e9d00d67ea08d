"""Kernel and pipeline benchmarks: ``python -m bench [NAMES] [--json FILE]``.

Each ``bench/bench_<name>.py`` module defines ``register(suite)`` and adds cases to the suite with
:meth:`bench.harness.Suite.add`; a case runs our kernel and the best CPU library doing the same job
on the same inputs, in the same process and run. ``python -m bench.report`` writes the latest
``--json`` result of each benchmark into docs/benchmarks.md.
"""
