"""Integrators: scipy's ODE solvers (ode.py) and blockflow's SDE solvers."""
