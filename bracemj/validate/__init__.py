"""Physics validation of bracemj: Eq. 1 against MuJoCo's contact forces, MuJoCo's soft
contact explained, energy balances and independent rigid-body dynamics.

``bracemj validate`` (:mod:`bracemj.validate.cli`) runs every check family and writes one
self-contained ``report.html`` and ``validation.json``.
"""
