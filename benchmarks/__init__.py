"""holoplan's benchmark suite: ``python -m benchmarks`` writes docs/benchmarks.md and .json.

Measures, in one run on one machine, the planner in-process, two peers (CasADi + IPOPT
direct multiple shooting, python-control's ``flatsys.point_to_point``), the HTTP service
under load on loopback, its memory, and how time and sizes scale with the sample rate and
the duration. Every comparison is a ratio of medians measured in the same run.

Benchmark-only dependencies (casadi, control, matplotlib) are imported here and never by
``planner`` or ``service``.
"""
