# rastrigin, 10 dimensions, variant asymmetric (see vprsearch/objectives/functions.py).
# The error f - f* is minimised; its optimum is 0. "shifted" draws the optimum
# o ~ U(0.8 lb, 0.8 ub) from the run seed, so every seed is a different problem.
name: rastrigin_asymmetric
description: "rastrigin in 10-d on [-1.28, 5.12]^10, variant asymmetric; the error f - f* (0 at the optimum)"
objective: {function: rastrigin, variant: asymmetric}
params:
  x: {type: float, low: -1.28, high: 5.12, size: 10}
grid: {points: 3}
