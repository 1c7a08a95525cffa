"""Peers: adapters that run other libraries' estimators behind the fgquad Estimator protocol."""
