# griewank, 10 dimensions, variant shifted (see vprsearch/objectives/functions.py).
# The error f - f* is minimised; its optimum is 0. "shifted" draws the optimum
# o ~ U(0.8 lb, 0.8 ub) from the run seed, so every seed is a different problem.
name: griewank
description: "griewank in 10-d on [-600, 600]^10, variant shifted; the error f - f* (0 at the optimum)"
objective: {function: griewank, variant: shifted}
params:
  x: {type: float, low: -600, high: 600, size: 10}
grid: {points: 3}
