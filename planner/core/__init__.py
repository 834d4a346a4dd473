"""The chained-form core: the holonomy form table, closed-form plans and their check.

``plan`` builds a :class:`ChainedPlan` (exact sinusoid sums), ``simulate`` checks any
chained motion by independent DOP853 integration. Nothing here knows of the arm or of
the design options built on top.
"""

__all__: list[str] = []
