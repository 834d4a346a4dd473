"""Design options beyond the paper, built on the core and the arm.

Selection of form, sign, order and ratio; limits and the shortest duration;
effort-optimal refinement; obstacles and their avoidance; the singularity and
smoothness checks.
"""

__all__: list[str] = []
