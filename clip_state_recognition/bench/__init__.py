"""Benchmarks (``make bench``): they measure and write ``doc/PERFORMANCE.md``; not tests.

Each module listed in :data:`SECTIONS` provides ``run(*, quick: bool) -> str``, returning a
Markdown section with the figures it measured in this run.
"""

SECTIONS: tuple[str, ...] = ("ga", "embedding", "encoders", "bundle", "optimizers", "lp_step",
                            "node", "node_backends", "cameras", "triton")
