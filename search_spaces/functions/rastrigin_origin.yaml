# rastrigin, 10 dimensions, variant origin (see vprsearch/objectives/functions.py).
# The error f - f* is minimised; its optimum is 0. "shifted" draws the optimum
# o ~ U(0.8 lb, 0.8 ub) from the run seed, so every seed is a different problem.
name: rastrigin_origin
description: "rastrigin in 10-d on [-5.12, 5.12]^10, variant origin; the error f - f* (0 at the optimum)"
objective: {function: rastrigin, variant: origin}
params:
  x: {type: float, low: -5.12, high: 5.12, size: 10}
grid: {points: 3}
