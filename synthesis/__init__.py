"""LMI synthesis of the observer and controller gains (Theorems 1-4), numpy + cvxpy."""
