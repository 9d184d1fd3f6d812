"""Experiments: the standard figures and the sweeps behind them."""
