"""Solvers step particle State on a Surface; they share integration and surface walking."""
