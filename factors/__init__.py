"""The factor library the fgquad graph is built from.

One module per factor family, each a pure residual with analytic Jacobians plus a
``make_*_factor(keys, measurement, noise)`` that binds it for GTSAM. The factor
families arrive with the factor-graph back end.
"""
