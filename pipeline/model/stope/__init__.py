"""Stope design over several sublevels from a fitted two-zone law (docs/stope.md).

Pure modules (numpy/scipy): ``layout`` (the layout file, validated), ``kinematics`` (the
drawn funnel as a map: gradients and deformation, closed form), ``counting`` (how much of
a set of cells a drawn quantity takes), ``track`` (sublevel-by-sublevel Lagrangian tracking,
mass balance), ``bands`` (5/50/95 % bands from the fit's covariance), ``search`` (the grid of
intervals, offsets and cut-offs, its Pareto front and the best layout), ``scheme`` (a
scheme's stope from its default fit, and its status).
"""
