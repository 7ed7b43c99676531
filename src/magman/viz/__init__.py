"""Figures and plots (matplotlib); one module per topic."""
