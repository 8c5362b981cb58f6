"""spanbo: hedged Bayesian optimisation of a spanwise-oscillating flat plate."""

__version__ = "0.1.0"
