import mav6  # noqa: F401 - first: it sets numba's optimisation level before numba loads
