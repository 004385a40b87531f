"""Benchmarks (``make bench``): they measure and write ``doc/PERFORMANCE.md``; not tests.

Each module of :data:`SECTIONS` has ``run(*, quick: bool) -> str``, the Markdown section of the
figures it measured. The file is rewritten whole, so each section prints its lasting notes.
"""

SECTIONS: tuple[str, ...] = ("ga", "embedding", "encoders", "bundle", "optimizers", "lp_step",
                            "node", "node_backends", "node_reuse", "cameras", "triton")
