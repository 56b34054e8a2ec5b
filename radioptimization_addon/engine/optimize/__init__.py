"""Optimization of a lighting design, by concern:

- ``evaluation.py``: BoundProblem, a design problem over a model: evaluation of a design and exact
  (adjoint) or finite-difference gradients.
- ``run.py``: what the methods share (normalized view, iteration record, callback, best so far).
- ``penalty.py``: the augmented-Lagrangian L-BFGS-B (default) and the paper's penalty method.
- ``constrained.py``: SLSQP and trust-constr with the goals as true constraints.
- ``multistart.py``: ``optimize`` (multi-start, the best kept) and its OptimizationResult.
"""

from .evaluation import BoundProblem, Evaluation, build_problem
from .multistart import OptimizationResult, optimize
from .run import IterationInfo

__all__ = ["BoundProblem", "Evaluation", "IterationInfo", "OptimizationResult", "build_problem", "optimize"]
