# schwefel_2_26, 10 dimensions, variant shifted (see vprsearch/objectives/functions.py).
# The error f - f* is minimised; its optimum is 0. "shifted" draws the optimum
# o ~ U(0.8 lb, 0.8 ub) from the run seed, so every seed is a different problem.
name: schwefel_2_26
description: "schwefel_2_26 in 10-d on [-500, 500]^10, variant shifted; the error f - f* (0 at the optimum)"
objective: {function: schwefel_2_26, variant: shifted}
params:
  x: {type: float, low: -500, high: 500, size: 10}
grid: {points: 3}
