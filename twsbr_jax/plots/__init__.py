"""Figures of single runs and of Monte Carlo studies (matplotlib, Agg)."""
