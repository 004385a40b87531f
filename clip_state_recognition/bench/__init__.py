"""Benchmarks (``make bench``): they measure and write ``doc/PERFORMANCE.md``; not tests.

Each module listed in :data:`SECTIONS` provides ``run(*, quick: bool) -> str``, returning a
Markdown section with the figures it measured in this run. ``make bench`` rewrites
``doc/PERFORMANCE.md`` whole, so a section prints its lasting notes itself (method, how to read
a table, what was tried and rejected, with the date of a figure it does not re-measure); the
file is not edited by hand.
"""

SECTIONS: tuple[str, ...] = ("ga", "embedding", "encoders", "bundle", "optimizers", "lp_step",
                            "node", "node_backends", "node_reuse", "cameras", "triton")
