"""The paper's Section 4 arm: its model, the chained transform, arm plans and their check.

Built on :mod:`planner.core`; knows nothing of the design options in
:mod:`planner.options`.
"""

__all__: list[str] = []
