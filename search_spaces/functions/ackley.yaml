# ackley, 10 dimensions, variant shifted (see vprsearch/objectives/functions.py).
# The error f - f* is minimised; its optimum is 0. "shifted" draws the optimum
# o ~ U(0.8 lb, 0.8 ub) from the run seed, so every seed is a different problem.
name: ackley
description: "ackley in 10-d on [-32, 32]^10, variant shifted; the error f - f* (0 at the optimum)"
objective: {function: ackley, variant: shifted}
params:
  x: {type: float, low: -32, high: 32, size: 10}
grid: {points: 3}
